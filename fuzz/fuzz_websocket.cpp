// WebSocket framing (websocket.hpp): WsReader must give the same events and the same verdict
// whether the stream arrives whole or in small chunks; every Message is within the limit, every
// control payload within 125 bytes; a Message re-framed by a client decodes to itself.
// Input: byte 0 picks the message limit and the chunk size; the rest is the stream.
#include <cstdint>
#include <vector>

#include "vw/net/websocket.hpp"

namespace {

struct Drained {
  std::vector<vw::net::WsEvent> events;
  bool failed = false;
  vw::net::WsClose code = vw::net::WsClose::NoStatus;
};

Drained drain(std::span<const std::uint8_t> stream, std::size_t chunk, std::size_t limit) {
  Drained d;
  vw::net::WsReader reader(limit);
  for (std::size_t at = 0; at < stream.size() && !d.failed; at += chunk) {
    auto fed = reader.feed(stream.subspan(at, std::min(chunk, stream.size() - at)));
    if (!fed) {
      d.failed = true;
      d.code = fed.error().code;
    }
    while (auto e = reader.pop()) d.events.push_back(std::move(*e));
  }
  return d;
}

bool same(const Drained& a, const Drained& b) {
  if (a.failed != b.failed || a.code != b.code || a.events.size() != b.events.size()) return false;
  for (std::size_t i = 0; i < a.events.size(); ++i) {
    const auto &x = a.events[i], &y = b.events[i];
    if (x.kind != y.kind || x.payload != y.payload || x.close_code != y.close_code ||
        x.close_reason != y.close_reason)
      return false;
  }
  return true;
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  if (size < 1) return 0;
  const std::size_t limit = 16 + std::size_t{data[0]} * 64;
  const std::size_t chunk = 1 + data[0] % 13;
  const std::span<const std::uint8_t> stream(data + 1, size - 1);
  const Drained whole = drain(stream, stream.size() + 1, limit);
  const Drained pieces = drain(stream, chunk, limit);
  // Pieces may stop at the first error while whole saw the same error: events up to it agree.
  if (!same(whole, pieces)) __builtin_trap();
  for (const auto& e : whole.events) {
    using K = vw::net::WsEvent::Kind;
    if (e.kind == K::Message && e.payload.size() > limit) __builtin_trap();
    if ((e.kind == K::Ping || e.kind == K::Pong) && e.payload.size() > 125) __builtin_trap();
    if (e.kind != K::Message) continue;
    // As a client would send it: masked with a fixed key.
    std::vector<std::uint8_t> f = vw::net::ws_frame(vw::net::WsOpcode::Binary, e.payload);
    const std::size_t header = f.size() - e.payload.size();
    f[1] |= 0x80;
    const std::uint8_t mask[4] = {9, 8, 7, 6};
    f.insert(f.begin() + static_cast<std::ptrdiff_t>(header), mask, mask + 4);
    for (std::size_t i = 0; i < e.payload.size(); ++i) f[header + 4 + i] ^= mask[i % 4];
    const Drained again = drain(f, f.size(), limit);
    if (again.failed || again.events.size() != 1 || again.events[0].payload != e.payload)
      __builtin_trap();
  }
  return 0;
}
