// The WebSocket endpoint (/ws on the HTTP listener, docs/PROTOCOL.md section 1a): RFC 6455 framing
// as bytes (net/websocket.hpp), the opening handshake, and the real server over loopback: a
// browser-like client joins and streams; garbage, unmasked, oversized, text and fragmented
// frames are refused with the right close code; pings are answered; 300 idle upgraded sockets
// stay bounded by the handshake pool while a TCP client keeps receiving snapshots.
#include <arpa/inet.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/resource.h>
#include <sys/socket.h>
#include <unistd.h>

#include <chrono>
#include <future>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include <gtest/gtest.h>

#include "cli_runner.hpp"
#include "server_harness.hpp"
#include "test_server_world.hpp"

#include "vw/net/websocket.hpp"
#include "vw/server/http.hpp"

namespace {

using namespace std::chrono_literals;
using vw::net::WsClose;
using vw::net::WsEvent;
using vw::net::WsOpcode;
using vw::net::WsReader;
using Clock = std::chrono::steady_clock;

std::span<const std::uint8_t> bytes_of(std::string_view s) {
  return {reinterpret_cast<const std::uint8_t*>(s.data()), s.size()};
}

// A client frame: masked with `mask`, FIN as given.
std::vector<std::uint8_t> client_frame(WsOpcode op, std::span<const std::uint8_t> payload,
                                       bool fin = true, bool masked = true,
                                       std::array<std::uint8_t, 4> mask = {1, 2, 3, 4}) {
  std::vector<std::uint8_t> f = vw::net::ws_frame(op, payload);
  if (!fin) f[0] &= 0x7F;
  if (!masked) return f;
  const std::size_t header = f.size() - payload.size();
  f[1] |= 0x80;
  f.insert(f.begin() + static_cast<std::ptrdiff_t>(header), mask.begin(), mask.end());
  for (std::size_t i = 0; i < payload.size(); ++i) f[header + 4 + i] ^= mask[i % 4];
  return f;
}

TEST(WebSocket, AcceptKeyIsTheRfcExample) {
  // RFC 6455 section 1.3.
  EXPECT_EQ(vw::net::websocket_accept("dGhlIHNhbXBsZSBub25jZQ=="), "s3pPLMBiTxaQ9kYGzzhZRbK+xOo=");
  // FIPS 180-4 examples.
  auto hex = [](std::array<std::uint8_t, 20> d) {
    std::string s;
    for (auto b : d) s += "0123456789abcdef"[b >> 4], s += "0123456789abcdef"[b & 15];
    return s;
  };
  EXPECT_EQ(hex(vw::net::sha1(bytes_of("abc"))), "a9993e364706816aba3e25717850c26c9cd0d89d");
  EXPECT_EQ(hex(vw::net::sha1(bytes_of(""))), "da39a3ee5e6b4b0d3255bfef95601890afd80709");
  EXPECT_EQ(
      hex(vw::net::sha1(bytes_of("abcdbcdecdefdefgefghfghighijhijkijkljklmklmnlmnomnopnopq"))),
      "84983e441c3bd26ebaae4aa1f95129e5e54670f1");
  EXPECT_TRUE(vw::net::valid_websocket_key("dGhlIHNhbXBsZSBub25jZQ=="));
  EXPECT_FALSE(vw::net::valid_websocket_key("dGhlIHNhbXBsZSBub25jZQ"));
  EXPECT_FALSE(vw::net::valid_websocket_key("dGhlIHNhbXBsZSBub25j*Q=="));
}

TEST(WebSocket, ReadsMaskedMessagesWholeOrFragmentedAndByteByByte) {
  std::vector<std::uint8_t> payload(70000);
  std::mt19937 rng(7);
  for (auto& b : payload) b = static_cast<std::uint8_t>(rng());
  std::vector<std::uint8_t> stream;
  auto add = [&](std::vector<std::uint8_t> f) { stream.insert(stream.end(), f.begin(), f.end()); };
  add(client_frame(WsOpcode::Binary, std::span(payload).first(10)));
  add(client_frame(WsOpcode::Binary, std::span(payload).first(300)));  // 16-bit length
  add(client_frame(WsOpcode::Binary, payload));                        // 64-bit length
  // Fragmented, with a ping between the fragments (allowed: RFC 6455 5.4).
  add(client_frame(WsOpcode::Binary, std::span(payload).subspan(0, 100), false));
  add(client_frame(WsOpcode::Ping, bytes_of("hi")));
  add(client_frame(WsOpcode::Continuation, std::span(payload).subspan(100, 100), false));
  add(client_frame(WsOpcode::Continuation, std::span(payload).subspan(200, 50)));
  add(client_frame(WsOpcode::Close, std::vector<std::uint8_t>{0x03, 0xE8, 'o', 'k'}));
  add(client_frame(WsOpcode::Binary, bytes_of("after close: ignored")));

  for (const bool byte_by_byte : {false, true}) {
    WsReader r(100000);
    std::vector<WsEvent> events;
    if (byte_by_byte) {
      for (std::uint8_t b : stream) {
        ASSERT_TRUE(r.feed(std::span(&b, 1)));
        while (auto e = r.pop()) events.push_back(std::move(*e));
      }
    } else {
      ASSERT_TRUE(r.feed(stream));
      while (auto e = r.pop()) events.push_back(std::move(*e));
    }
    ASSERT_EQ(events.size(), 6u);
    EXPECT_EQ(events[0].payload, std::vector<std::uint8_t>(payload.begin(), payload.begin() + 10));
    EXPECT_EQ(events[1].payload.size(), 300u);
    EXPECT_EQ(events[2].payload, payload);
    EXPECT_EQ(events[3].kind, WsEvent::Kind::Ping);
    EXPECT_EQ(events[3].payload, std::vector<std::uint8_t>({'h', 'i'}));
    EXPECT_EQ(events[4].kind, WsEvent::Kind::Message);
    EXPECT_EQ(events[4].payload, std::vector<std::uint8_t>(payload.begin(), payload.begin() + 250));
    EXPECT_EQ(events[5].kind, WsEvent::Kind::Close);
    EXPECT_EQ(events[5].close_code, WsClose::Normal);
    EXPECT_EQ(events[5].close_reason, "ok");
    EXPECT_TRUE(r.closed());
  }
}

// Each bad stream gets its close code, and the error is sticky.
TEST(WebSocket, RefusesWhatRfc6455Forbids) {
  struct Case {
    const char* what;
    std::vector<std::uint8_t> bytes;
    WsClose code;
  };
  const std::vector<std::uint8_t> small(10, 7), big(2000, 7);
  auto reserved = client_frame(WsOpcode::Binary, small);
  reserved[0] |= 0x40;
  auto opcode3 = client_frame(WsOpcode::Binary, small);
  opcode3[0] = 0x83;
  auto long_ping = client_frame(WsOpcode::Ping, std::vector<std::uint8_t>(126, 1));
  auto fragmented_ping = client_frame(WsOpcode::Ping, small, false);
  auto continuation = client_frame(WsOpcode::Continuation, small);
  auto nested = client_frame(WsOpcode::Binary, small, false);
  auto second = client_frame(WsOpcode::Binary, small);
  nested.insert(nested.end(), second.begin(), second.end());
  std::vector<std::uint8_t> non_minimal = {0x82, 0x80 | 126, 0, 5, 1, 2, 3, 4, 0, 0, 0, 0, 0};
  auto bad_close = client_frame(WsOpcode::Close, std::vector<std::uint8_t>{0x03, 0xED});  // 1005
  auto one_byte_close = client_frame(WsOpcode::Close, std::vector<std::uint8_t>{0x03});
  auto bad_utf8 = client_frame(WsOpcode::Close, std::vector<std::uint8_t>{0x03, 0xE8, 0xC0, 0x80});
  std::vector<std::uint8_t> frag_over(client_frame(WsOpcode::Binary, big, false));
  auto more = client_frame(WsOpcode::Continuation, big);
  frag_over.insert(frag_over.end(), more.begin(), more.end());
  const std::vector<Case> cases = {
      {"unmasked", client_frame(WsOpcode::Binary, small, true, false), WsClose::ProtocolError},
      {"reserved bit", reserved, WsClose::ProtocolError},
      {"unknown opcode", opcode3, WsClose::ProtocolError},
      {"text", client_frame(WsOpcode::Text, bytes_of("hello")), WsClose::UnsupportedData},
      {"oversized", client_frame(WsOpcode::Binary, std::vector<std::uint8_t>(3001, 0)),
       WsClose::TooBig},
      {"oversized when reassembled", frag_over, WsClose::TooBig},
      {"control over 125", long_ping, WsClose::ProtocolError},
      {"fragmented control", fragmented_ping, WsClose::ProtocolError},
      {"continuation first", continuation, WsClose::ProtocolError},
      {"message inside a message", nested, WsClose::ProtocolError},
      {"length not minimal", non_minimal, WsClose::ProtocolError},
      {"close code 1005", bad_close, WsClose::ProtocolError},
      {"1-byte close", one_byte_close, WsClose::ProtocolError},
      {"close reason not UTF-8", bad_utf8, WsClose::InvalidPayload},
      {"HTTP garbage",
       std::vector<std::uint8_t>(bytes_of("GET / HTTP/1.1\r\n").begin(),
                                 bytes_of("GET / HTTP/1.1\r\n").end()),
       WsClose::ProtocolError},
  };
  for (const Case& c : cases) {
    WsReader r(3000);
    auto fed = r.feed(c.bytes);
    ASSERT_FALSE(fed) << c.what;
    EXPECT_EQ(fed.error().code, c.code) << c.what << ": " << fed.error().message;
    EXPECT_FALSE(r.feed(client_frame(WsOpcode::Binary, small))) << c.what << ": not sticky";
  }
  // A 64-bit length announcing 2^62 bytes is refused from the header alone.
  WsReader r(3000);
  std::vector<std::uint8_t> huge = {0x82, 0x80 | 127, 0x40, 0, 0, 0, 0, 0, 0, 0};
  auto fed = r.feed(huge);
  ASSERT_FALSE(fed);
  EXPECT_EQ(fed.error().code, WsClose::TooBig);
}

TEST(WebSocket, ServerFramesAndCloseReasons) {
  std::vector<std::uint8_t> p(70000, 9);
  for (std::size_t n : {0u, 125u, 126u, 65535u, 65536u, 70000u}) {
    const auto f = vw::net::ws_frame(WsOpcode::Binary, std::span(p).first(n));
    EXPECT_EQ(f[0], 0x82);
    EXPECT_EQ(f[1] & 0x80, 0) << "a server frame is never masked";
    const std::size_t header = n < 126 ? 2 : n <= 65535 ? 4 : 10;
    EXPECT_EQ(f.size(), header + n);
  }
  // A reason cut at 123 bytes never ends inside a UTF-8 sequence.
  std::string reason(122, 'a');
  reason += "\xC3\xA9";  // one 2-byte character across the cut
  const auto c = vw::net::ws_close(WsClose::TooBig, reason);
  ASSERT_EQ(c[1], 2 + 122);
  EXPECT_EQ(c[2] << 8 | c[3], 1009);
}

TEST(WebSocket, HandshakeNamesTheHeaderAtFault) {
  auto parse = [](std::string head) { return vw::server::http::parse_request(head).request; };
  const std::string ok =
      "GET /ws HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nConnection: keep-alive, Upgrade\r\n"
      "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n";
  const auto req = parse(ok);
  ASSERT_TRUE(vw::server::http::is_websocket_request(req));
  const auto hs = vw::server::http::websocket_handshake(req);
  EXPECT_TRUE(hs.ok);
  EXPECT_NE(hs.response.find("101 Switching Protocols"), std::string::npos);
  EXPECT_NE(hs.response.find("Sec-WebSocket-Accept: s3pPLMBiTxaQ9kYGzzhZRbK+xOo="),
            std::string::npos);
  auto with = [&](std::string from, std::string to) {
    std::string s = ok;
    s.replace(s.find(from), from.size(), to);
    return vw::server::http::websocket_handshake(parse(s));
  };
  EXPECT_NE(with("Version: 13", "Version: 8").response.find("426"), std::string::npos);
  EXPECT_NE(with("keep-alive, Upgrade", "keep-alive").response.find("Connection"),
            std::string::npos);
  EXPECT_NE(with("dGhlIHNhbXBsZSBub25jZQ==", "short").response.find("Sec-WebSocket-Key"),
            std::string::npos);
  EXPECT_NE(with("Host: x\r\n", "").response.find("Host"), std::string::npos);
  EXPECT_FALSE(with("Host: x\r\n", "").ok);
  EXPECT_FALSE(
      vw::server::http::is_websocket_request(parse("GET /ws HTTP/1.1\r\nHost: x\r\n\r\n")));
}

// ---- over loopback ----

int connect_to(std::uint16_t port) {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_port = htons(port);
  ::inet_pton(AF_INET, "127.0.0.1", &a.sin_addr);
  if (::connect(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0) {
    ::close(fd);
    return -1;
  }
  return fd;
}

// A browser's side over a blocking socket: the upgrade, then masked binary messages each
// carrying one TCP frame, the server's messages parsed back into frames.
class WsClient {
 public:
  explicit WsClient(std::uint16_t http_port) : fd_(connect_to(http_port)) {}
  ~WsClient() {
    if (fd_ >= 0) ::close(fd_);
  }
  WsClient(const WsClient&) = delete;
  WsClient& operator=(const WsClient&) = delete;

  // The HTTP status of the answer to the upgrade (101 when upgraded).
  int upgrade(std::chrono::milliseconds timeout = 3000ms) {
    const std::string req =
        "GET /ws HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
        "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n";
    send_raw(bytes_of(req));
    const auto deadline = Clock::now() + timeout;
    while (in_.find("\r\n\r\n") == std::string::npos && read_some(deadline)) {
    }
    const auto end = in_.find("\r\n\r\n");
    if (end == std::string::npos || !in_.starts_with("HTTP/1.1 ")) return 0;
    const int status = std::atoi(in_.c_str() + 9);
    in_.erase(0, end + 4);
    return status;
  }
  void send_raw(std::span<const std::uint8_t> b) { ::send(fd_, b.data(), b.size(), MSG_NOSIGNAL); }
  void send_envelope(const std::vector<std::uint8_t>& env) {
    send_raw(client_frame(WsOpcode::Binary, channel_.frame(env)));
  }
  vwtest::ClientChannel& channel() { return channel_; }

  struct Frame {
    std::uint8_t opcode = 0;
    std::vector<std::uint8_t> payload;
  };
  // The next server frame, or nullopt on timeout or close of the socket.
  std::optional<Frame> next(std::chrono::milliseconds timeout = 3000ms) {
    const auto deadline = Clock::now() + timeout;
    for (;;) {
      if (in_.size() >= 2) {
        std::size_t len = static_cast<std::uint8_t>(in_[1]) & 0x7F, h = 2;
        if (len == 126 && in_.size() >= 4) {
          len = static_cast<std::uint8_t>(in_[2]) << 8 | static_cast<std::uint8_t>(in_[3]);
          h = 4;
        } else if (len == 127 && in_.size() >= 10) {
          len = 0;
          for (int i = 0; i < 8; ++i) len = len << 8 | static_cast<std::uint8_t>(in_[2 + i]);
          h = 10;
        }
        if (len < 126 || h > 2) {
          if (in_.size() >= h + len) {
            Frame f{static_cast<std::uint8_t>(in_[0] & 0x0F), {}};
            f.payload.assign(in_.begin() + static_cast<std::ptrdiff_t>(h),
                             in_.begin() + static_cast<std::ptrdiff_t>(h + len));
            in_.erase(0, h + len);
            return f;
          }
        }
      }
      if (!read_some(deadline)) return std::nullopt;
    }
  }
  // The next envelope of this message type (opening sealed frames), skipping others.
  std::optional<std::vector<std::uint8_t>> wait_for(vw::proto::Message type,
                                                    std::chrono::milliseconds timeout = 3000ms) {
    const auto deadline = Clock::now() + timeout;
    while (Clock::now() < deadline) {
      auto f = next(std::chrono::duration_cast<std::chrono::milliseconds>(deadline - Clock::now()));
      if (!f) return std::nullopt;
      if (f->opcode != 0x2 || f->payload.size() < 4) continue;
      auto env = channel_.receive(std::span(f->payload).subspan(4));
      if (!env) return std::nullopt;
      auto open = vw::net::open_message(*env);
      if (open && (*open)->message_type() == type) return env;
    }
    return std::nullopt;
  }
  // The close code of the first Close frame from the server (0: none came).
  int close_code(std::chrono::milliseconds timeout = 3000ms) {
    const auto deadline = Clock::now() + timeout;
    while (Clock::now() < deadline) {
      auto f = next(std::chrono::duration_cast<std::chrono::milliseconds>(deadline - Clock::now()));
      if (!f) return 0;
      if (f->opcode == 0x8 && f->payload.size() >= 2) return f->payload[0] << 8 | f->payload[1];
    }
    return 0;
  }

 private:
  bool read_some(Clock::time_point deadline) {
    const auto left =
        std::chrono::duration_cast<std::chrono::milliseconds>(deadline - Clock::now());
    if (left.count() <= 0) return false;
    pollfd p{fd_, POLLIN, 0};
    if (::poll(&p, 1, static_cast<int>(left.count())) <= 0) return false;
    char buf[65536];
    const ssize_t n = ::recv(fd_, buf, sizeof buf, 0);
    if (n <= 0) return false;
    in_.append(buf, static_cast<std::size_t>(n));
    return true;
  }
  int fd_;
  std::string in_;
  vwtest::ClientChannel channel_;
};

std::unique_ptr<vw::server::Server> start_ws_server() {
  vw::server::ServerConfig config;
  config.http_port = 0;
  return vwtest::start_server(config);
}

bool join(WsClient& c) {
  if (c.upgrade() != 101) return false;
  vw::net::HelloInfo h;
  h.client_name = "ws";
  h.tcp_only = true;
  c.send_envelope(c.channel().hello(h));
  return c.wait_for(vw::proto::Message::Welcome).has_value();
}

TEST(WebSocketServer, ABrowserJoinsAndReceivesSnapshotsOverTcpOnlyMode) {
  auto server = start_ws_server();
  ASSERT_TRUE(server);
  WsClient c(server->http_port());
  ASSERT_TRUE(join(c));
  ASSERT_TRUE(c.wait_for(vw::proto::Message::Catalogue));
  auto snap = c.wait_for(vw::proto::Message::Snapshot);
  ASSERT_TRUE(snap);
  // A ping gets its pong with the same payload; then a Ping message gets a Pong.
  c.send_raw(client_frame(WsOpcode::Ping, bytes_of("abc")));
  bool pong = false;
  for (int i = 0; i < 200 && !pong; ++i) {
    auto f = c.next();
    ASSERT_TRUE(f);
    pong = f->opcode == 0xA && f->payload == std::vector<std::uint8_t>({'a', 'b', 'c'});
  }
  EXPECT_TRUE(pong);
  c.send_envelope(vw::net::build_ping({.client_time_us = 1}));
  EXPECT_TRUE(c.wait_for(vw::proto::Message::Pong));
  // Our Close is answered with the server's, and the session ends.
  c.send_raw(client_frame(WsOpcode::Close, std::vector<std::uint8_t>{0x03, 0xE8}));
  EXPECT_EQ(c.close_code(), 1000);
}

TEST(WebSocketServer, AClientThatOmitsTcpOnlyIsStillStreamedByFrames) {
  // A WebSocket cannot carry datagrams: the server makes its session TCP only (Welcome's
  // udp_port 0) even when the Hello forgets the flag, so snapshots still arrive.
  auto server = start_ws_server();
  ASSERT_TRUE(server);
  WsClient c(server->http_port());
  ASSERT_EQ(c.upgrade(), 101);
  vw::net::HelloInfo h;
  h.client_name = "forgetful";
  h.tcp_only = false;
  c.send_envelope(c.channel().hello(h));
  auto welcome = c.wait_for(vw::proto::Message::Welcome);
  ASSERT_TRUE(welcome);
  auto open = vw::net::open_message(*welcome);
  ASSERT_TRUE(open);
  EXPECT_EQ((*open)->message_as_Welcome()->udp_port(), 0);
  EXPECT_TRUE(c.wait_for(vw::proto::Message::Snapshot));
}

TEST(WebSocketServer, HostileFramesGetTheirCloseCodeAndTheSessionEnds) {
  auto server = start_ws_server();
  ASSERT_TRUE(server);
  const std::uint16_t port = server->http_port();
  const std::vector<std::uint8_t> small(8, 1);
  struct Case {
    const char* what;
    std::vector<std::uint8_t> bytes;
    int code;
  };
  std::vector<std::uint8_t> garbage(64);
  std::mt19937 rng(3);
  for (auto& b : garbage) b = static_cast<std::uint8_t>(rng() | 0x80);  // masked bit set
  garbage[0] = 0xFF;                                                    // reserved bits
  const std::vector<Case> cases = {
      {"unmasked", client_frame(WsOpcode::Binary, small, true, false), 1002},
      {"text", client_frame(WsOpcode::Text, bytes_of("{}")), 1003},
      {"over 64 KiB + 4", client_frame(WsOpcode::Binary, std::vector<std::uint8_t>(70000, 0)),
       1009},
      {"garbage", garbage, 1002},
  };
  for (const Case& k : cases) {
    WsClient c(port);
    ASSERT_TRUE(join(c)) << k.what;
    c.send_raw(k.bytes);
    EXPECT_EQ(c.close_code(), k.code) << k.what;
  }
  // A frame split over many messages and fragments still makes one Ping (the bytes are a
  // stream), and a message holding an empty frame is Malformed: Error, then Close.
  WsClient c(port);
  ASSERT_TRUE(join(c));
  const auto ping = c.channel().frame(vw::net::build_ping({.client_time_us = 5}));
  c.send_raw(client_frame(WsOpcode::Binary, std::span(ping).first(3), false));
  c.send_raw(client_frame(WsOpcode::Continuation, std::span(ping).subspan(3, 5), true));
  c.send_raw(client_frame(WsOpcode::Binary, std::span(ping).subspan(8)));
  EXPECT_TRUE(c.wait_for(vw::proto::Message::Pong));
  c.send_raw(client_frame(WsOpcode::Binary, std::vector<std::uint8_t>{0, 0, 0, 0}));
  EXPECT_TRUE(c.wait_for(vw::proto::Message::Error));
  EXPECT_EQ(c.close_code(), 1000);
}

TEST(WebSocketServer, IdleSocketsAreBoundedWhileAClientKeepsStreaming) {
  vw::server::ServerConfig config;
  config.http_port = 0;
  config.max_handshakes = 256;
  config.max_handshakes_per_address = 256;
  auto server = vwtest::start_server(config);
  ASSERT_TRUE(server);
  vwtest::TestClient bot(server->tcp_port());
  ASSERT_TRUE(bot.join("bot", true));
  const auto t0 = Clock::now();
  std::vector<std::unique_ptr<WsClient>> idle;
  int upgraded = 0, refused = 0;
  for (int i = 0; i < 300; ++i) {
    auto c = std::make_unique<WsClient>(server->http_port());
    const int status = c->upgrade(2000ms);
    upgraded += status == 101;
    refused += status == 503;
    idle.push_back(std::move(c));
    if (i % 25 == 0) bot.poll(1ms);
  }
  // The bot keeps receiving snapshots over its TCP-only session meanwhile.
  const std::uint64_t before = bot.snapshots_completed();
  bot.poll(1000ms);
  const std::uint64_t during = bot.snapshots_completed() - before;
  std::printf(
      "300 idle WebSocket upgrades: %d upgraded, %d refused (503); the TCP client got "
      "%llu snapshots in 1 s; %.1f s\n",
      upgraded, refused, static_cast<unsigned long long>(during),
      std::chrono::duration<double>(Clock::now() - t0).count());
  EXPECT_LE(upgraded, 256) << "the handshake pool must bound upgraded sockets";
  EXPECT_GE(upgraded, 200);
  EXPECT_EQ(upgraded + refused, 300);
  EXPECT_GE(during, 5u) << "a TCP client's stream stalled while idle sockets piled up (an idle "
                           "world still sends a snapshot every 100 ms)";
  EXPECT_FALSE(bot.closed());
}

// The hostile-input treatment while real bots stream: 500 sockets on the WebSocket listener that
// never finish anything (half upgrade and then stay silent, half never send a byte) and three
// joined WebSocket sessions that never read what they are sent, against 10 vwbots by UDP at
// 60 Hz inputs. The bots must all stay joined and keep their snapshot rate: vwbots fails the run
// (exit 1) when any bot dropped or the slowest completed fewer than 30 snapshots/s (of 60: the
// margin is for a loaded CI machine; the figure is printed).
TEST(WebSocketServer, FiveHundredIdleSocketsAndSlowReadersLeaveBotsStreaming) {
  rlimit files{};
  ASSERT_EQ(::getrlimit(RLIMIT_NOFILE, &files), 0);
  if (files.rlim_cur < 2048 && files.rlim_max >= 2048) {
    files.rlim_cur = 2048;  // 500 sockets on each side, in this one process
    ASSERT_EQ(::setrlimit(RLIMIT_NOFILE, &files), 0);
  }
  vw::server::ServerConfig config;
  config.http_port = 0;
  auto server = vwtest::start_server(config);
  ASSERT_TRUE(server);
  const std::uint16_t http = server->http_port();
  const std::string report =
      ::testing::TempDir() + "vw-ws-bots-" + std::to_string(::getpid()) + ".json";
  auto bots = std::async(std::launch::async, [&] {
    return vwtest::run(VWBOTS_PATH, "--server 127.0.0.1:" + std::to_string(server->tcp_port()) +
                                        " --bots 10 --duration 6 --max-drops 0"
                                        " --min-snapshot-rate 30 --report " +
                                        report);
  });
  std::this_thread::sleep_for(1s);  // the bots have joined and stream
  std::vector<std::unique_ptr<WsClient>> slow;
  for (int i = 0; i < 3; ++i) {
    slow.push_back(std::make_unique<WsClient>(http));
    ASSERT_TRUE(join(*slow.back()));  // and from here on, never read
  }
  const auto upgrade = bytes_of(
      "GET /ws HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
      "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n");
  std::vector<int> idle;
  for (int i = 0; i < 500; ++i) {
    const int fd = connect_to(http);
    if (fd < 0) continue;  // the listener's backlog was full: also refused, also fine
    if (i % 2 == 0) ::send(fd, upgrade.data(), upgrade.size(), MSG_NOSIGNAL);
    idle.push_back(fd);
  }
  const vwtest::RunResult r = bots.get();
  std::printf("%zu idle sockets held, 3 WebSocket sessions not reading; vwbots:\n%s\n", idle.size(),
              r.out.c_str());
  EXPECT_EQ(r.status, 0) << r.out << r.err;
  EXPECT_GE(idle.size(), 400u);
  // The server still lets a newcomer in once the idle ones are gone.
  for (const int fd : idle) ::close(fd);
  slow.clear();
  WsClient late(http);
  EXPECT_TRUE(join(late));
  std::remove(report.c_str());
}

}  // namespace
