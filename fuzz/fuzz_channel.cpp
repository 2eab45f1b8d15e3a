// Sealed TCP frames (channel.hpp): the input as a stream of frames opened in order (a frame that
// opens is exactly the sealing of what it opened to; after a failure nothing opens), and the
// input as an envelope must seal and open back to itself, once.
#include <algorithm>
#include <cstdint>
#include <span>
#include <vector>

#include "fuzz_input.hpp"
#include "vw/net/channel.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace vw::net;
  const auto key = *SessionKey::from_bytes(vwfuzz::fuzz_key());
  const std::span<const std::uint8_t> bytes(data, size);
  FrameReader reader(kMaxClientFrameBytes);
  FrameOpener in(key, Direction::ClientToServer);
  FrameSealer again(key, Direction::ClientToServer);
  bool failed = false;
  if (reader.feed(bytes)) {
    while (auto p = reader.pop()) {
      auto plain = in.open(*p);
      if (failed && plain) __builtin_trap();  // a stream that failed stays failed
      if (!plain) {
        failed = true;
        continue;
      }
      // What opened is exactly what sealing it as that frame gives (so nothing else opens).
      auto f = again.seal(*plain, kMaxClientFrameBytes);
      if (!f || f->size() != p->size() + kFrameHeaderBytes ||
          !std::equal(p->begin(), p->end(), f->begin() + kFrameHeaderBytes))
        __builtin_trap();
    }
  }
  FrameSealer out(key, Direction::ServerToClient);
  auto sealed = out.seal(bytes, kMaxFrameBytes);
  if (size == 0) return sealed ? (__builtin_trap(), 0) : 0;
  if (!sealed) __builtin_trap();
  FrameOpener back(key, Direction::ServerToClient);
  auto plain = back.open(std::span(*sealed).subspan(kFrameHeaderBytes));
  if (!plain || *plain != std::vector<std::uint8_t>(bytes.begin(), bytes.end())) __builtin_trap();
  if (back.open(std::span(*sealed).subspan(kFrameHeaderBytes))) __builtin_trap();  // replayed
  return 0;
}
