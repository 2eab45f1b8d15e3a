#pragma once
// The client-session fuzz target's driver, also replayed by tests/test_fuzz_regressions.cpp.
// Input: records (fuzz_input.hpp) of TCP bytes (tag 0), raw datagrams (tag 1) and envelopes
// that the driver seals as the server would, with the Welcome's client id (tag 2: the seeds'
// Welcome carries vwfuzz::fuzz_key()); each record advances the clock by 5 ms.
#include <cstdint>
#include <memory>
#include <span>

#include "fuzz_input.hpp"
#include "vw/client/session.hpp"
#include "vw/protocol/datagram.hpp"

namespace vwfuzz {

struct SessionRun {
  bool streamed = false;  // reached Streaming
  vw::client::SessionState state = vw::client::SessionState::Connecting;
  std::uint64_t ticks_completed = 0;
};

inline SessionRun run_session_script(std::span<const std::uint8_t> input) {
  vw::client::ClientOptions opt;
  opt.name = "fuzz";
  opt.max_events = 64;
  vw::client::ClientSession s(opt, std::make_shared<vw::client::MeshCache>());
  const auto key = *vw::net::SessionKey::from_bytes(fuzz_key());
  std::int64_t now = 1'000'000;
  std::uint64_t sequence = 0;
  SessionRun run;
  s.on_connected(now);
  Records records(input);
  while (auto rec = records.next()) {
    now += 5'000;
    switch (rec->tag % 3) {
      case 0:
        s.on_tcp_bytes(rec->bytes, now);
        break;
      case 1:
        s.on_datagram(rec->bytes, now);
        break;
      default:
        if (auto d = vw::net::seal(key, vw::net::Direction::ServerToClient, s.client_id(),
                                   sequence++, rec->bytes)) {
          s.on_datagram(*d, now);
        }
        break;
    }
    s.advance(now);
    (void)s.take_tcp_bytes();
    (void)s.take_datagrams();
    (void)s.take_events();
    (void)s.poses_at(now);
    run.streamed = run.streamed || s.streaming();
    if (s.closed()) break;
  }
  run.state = s.state();
  run.ticks_completed = s.stats().ticks_completed;
  return run;
}

}  // namespace vwfuzz
