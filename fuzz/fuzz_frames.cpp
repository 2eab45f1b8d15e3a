// TCP framing (frames.hpp): FrameReader must give the same payloads and the same verdict
// whether the stream arrives whole or in small chunks, and frame() must round-trip each payload.
// Input: byte 0 picks the frame limit and the chunk size; the rest is the stream.
#include <cstdint>
#include <vector>

#include "vw/net/frames.hpp"

namespace {

struct Drained {
  std::vector<std::vector<std::uint8_t>> payloads;
  bool failed = false;
};

Drained drain(std::span<const std::uint8_t> stream, std::size_t chunk, std::size_t max_frame) {
  Drained d;
  vw::net::FrameReader reader(max_frame);
  for (std::size_t at = 0; at < stream.size() && !d.failed; at += chunk) {
    d.failed = !reader.feed(stream.subspan(at, std::min(chunk, stream.size() - at)));
    while (auto p = reader.pop()) d.payloads.emplace_back(p->begin(), p->end());
  }
  return d;
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  if (size < 1) return 0;
  const std::size_t max_frame = 16 + std::size_t{data[0]} * 64;
  const std::size_t chunk = 1 + data[0] % 13;
  const std::span<const std::uint8_t> stream(data + 1, size - 1);
  const Drained whole = drain(stream, stream.size() + 1, max_frame);
  const Drained pieces = drain(stream, chunk, max_frame);
  if (whole.failed != pieces.failed || whole.payloads != pieces.payloads) __builtin_trap();
  for (const auto& p : whole.payloads) {
    auto framed = vw::net::frame(p, max_frame);
    if (!framed || framed->size() != p.size() + vw::net::kFrameHeaderBytes) __builtin_trap();
    const Drained again = drain(*framed, framed->size(), max_frame);
    if (again.failed || again.payloads.size() != 1 || again.payloads[0] != p) __builtin_trap();
  }
  return 0;
}
