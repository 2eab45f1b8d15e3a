#pragma once
// The client-session fuzz target's driver, also replayed by tests/test_fuzz_regressions.cpp.
// The client joins a closed server with a connect token whose two session keys are
// vwfuzz::fuzz_key(). Input: records (fuzz_input.hpp) of raw TCP bytes (tag 0: the plain Accept
// or an Error, or anything), raw datagrams (tag 1), envelopes the driver seals as the server
// would, as a datagram with the Welcome's client id (tag 2) or as the next TCP frame (tag 3);
// each record advances the clock by 5 ms.
#include <cstdint>
#include <memory>
#include <span>

#include "fuzz_input.hpp"
#include "vw/client/session.hpp"
#include "vw/net/channel.hpp"
#include "vw/net/datagram.hpp"
#include "vw/net/token.hpp"

namespace vwfuzz {

struct SessionRun {
  bool streamed = false;  // reached Streaming
  vw::client::SessionState state = vw::client::SessionState::Connecting;
  std::uint64_t ticks_completed = 0;
};

inline SessionRun run_session_script(std::span<const std::uint8_t> input) {
  vw::client::ClientOptions opt;
  opt.name = "fuzz";
  const auto key = *vw::net::SessionKey::from_bytes(fuzz_key());
  vw::net::ConnectToken token;
  token.claims.client_id = 7;
  token.claims.server = "127.0.0.1:28777";
  token.claims.user = "fuzz";
  token.claims.client_to_server = token.claims.server_to_client = key;
  token.private_part.assign(64, 1);  // opaque to the client
  opt.auth_token = vw::net::encode_token(token);
  opt.max_events = 64;
  vw::client::ClientSession s(opt, std::make_shared<vw::client::MeshCache>());
  vw::net::FrameSealer frames(key, vw::net::Direction::ServerToClient);
  std::int64_t now = 1'000'000;
  std::uint64_t sequence = 0;
  SessionRun run;
  s.on_connected(now);
  Records records(input);
  while (auto rec = records.next()) {
    now += 5'000;
    switch (rec->tag % 4) {
      case 0:
        s.on_tcp_bytes(rec->bytes, now);
        break;
      case 1:
        s.on_datagram(rec->bytes, now);
        break;
      case 2:
        if (auto d = vw::net::seal(key, vw::net::Direction::ServerToClient, s.client_id(),
                                   sequence++, rec->bytes)) {
          s.on_datagram(*d, now);
        }
        break;
      default:
        if (auto f = frames.seal(rec->bytes, vw::net::kMaxMeshesFrameBytes)) {
          s.on_tcp_bytes(*f, now);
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
