// Envelopes (frames.hpp): the FlatBuffers Verifier, then the semantic checks of every message.
// open_message must accept exactly what open_envelope and check_envelope both accept.
#include <cstdint>
#include <span>

#include "vw/net/frames.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::span<const std::uint8_t> bytes(data, size);
  const auto env = vw::net::open_envelope(bytes, vw::net::kMaxClientFrameBytes);
  const auto msg = vw::net::open_message(bytes, vw::net::kMaxClientFrameBytes);
  if (!env) {
    if (msg) __builtin_trap();
    return 0;
  }
  const bool checked = vw::net::check_envelope(**env).has_value();
  if (checked != msg.has_value()) __builtin_trap();
  if (vw::net::message_name((*env)->message_type()).empty()) __builtin_trap();
  return 0;
}
