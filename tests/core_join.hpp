#pragma once
// A bot's connection to a ServerCore in process, as the network layer would hand it over: the
// Connected event, then its Hello (a key agreement, or `token`'s private part) as a TCP-only
// client's first frame. What the core answers is the caller's to read from its transport.
#include <optional>
#include <utility>

#include "test_channel.hpp"
#include "vw/net/token.hpp"
#include "vw/server/core.hpp"

namespace vwtest {

inline void connect_in_process(vw::server::ServerCore& core, vw::server::ConnId conn,
                               ClientChannel& channel, double now,
                               const std::optional<vw::net::ConnectToken>& token = {}) {
  using vw::server::NetEvent;
  NetEvent e;
  e.kind = NetEvent::Kind::Connected;
  e.conn = conn;
  core.handle(std::move(e), now);
  vw::net::HelloInfo h;
  h.client_name = "bot";
  h.tcp_only = true;
  NetEvent f;
  f.kind = NetEvent::Kind::Frame;
  f.conn = conn;
  f.bytes = channel.hello(h, token);
  core.handle(std::move(f), now);
}

}  // namespace vwtest
