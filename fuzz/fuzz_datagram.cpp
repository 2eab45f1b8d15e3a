// Sealed datagrams (datagram.hpp): peek_header and open with a replay window, on the input as a
// datagram; then the input as a payload must seal and open back to itself exactly once.
#include <cstdint>
#include <span>

#include "fuzz_input.hpp"
#include "vw/net/datagram.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace vw::net;
  const auto key = *SessionKey::from_bytes(vwfuzz::fuzz_key());
  const std::span<const std::uint8_t> bytes(data, size);
  for (const Direction d : {Direction::ClientToServer, Direction::ServerToClient}) {
    const auto peeked = peek_header(bytes);
    ReplayWindow window;
    const auto opened = open(key, d, bytes, &window);
    if (opened) {
      if (!peeked || peeked->sequence != opened->header.sequence) __builtin_trap();
      const auto again = open(key, d, bytes, &window);
      if (again || again.error().fault != DatagramFault::Replayed) __builtin_trap();
    }
  }
  if (size <= kMaxDatagramPayload) {
    // Any number a fresh window takes (at most ReplayWindow::kMaxJump past 0).
    const std::uint64_t seq =
        (size > 8 ? data[0] | (std::uint64_t{data[1]} << 8) : size) % (ReplayWindow::kMaxJump + 1);
    auto sealed = seal(key, Direction::ServerToClient, 7, seq, bytes);
    if (!sealed) __builtin_trap();
    ReplayWindow window;
    auto back = open(key, Direction::ServerToClient, *sealed, &window);
    if (!back || back->payload.size() != size || back->header.client_id != 7) __builtin_trap();
    if (size > 0 && !std::equal(bytes.begin(), bytes.end(), back->payload.begin()))
      __builtin_trap();
    if (open(key, Direction::ClientToServer, *sealed)) __builtin_trap();  // reflected
  }
  return 0;
}
