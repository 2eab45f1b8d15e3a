// The client library against an in-process server over loopback (ephemeral ports), the pure
// session core on bytes, and the vwclient / vwbots executables. Every wait is bounded.
#include <chrono>
#include <cstdio>
#include <fstream>
#include <string>
#include <thread>

#include <gtest/gtest.h>

#include <stb_image.h>
#include <nlohmann/json.hpp>
#include "test_server_world.hpp"

#include "cli_runner.hpp"
#include "vw/client/connection.hpp"
#include "vw/client/render.hpp"
#include "vw/geometry/primitives.hpp"
#include "vw/net/frames.hpp"
#include "vw/server/server.hpp"

#include <spdlog/spdlog.h>

namespace {

using namespace vw;
using namespace std::chrono_literals;
using client::ClientOptions;
using client::Connection;

using vwtest::start_server;

client::ServerAddress addr(const server::Server& s) {
  return {"127.0.0.1", s.tcp_port()};
}

std::unique_ptr<Connection> join(const server::Server& s, ClientOptions o = {},
                                 std::shared_ptr<client::MeshCache> cache = nullptr) {
  auto c = Connection::connect(addr(s), std::move(o), std::move(cache));
  EXPECT_TRUE(c) << (c ? "" : c.error().message);
  return c ? std::move(*c) : nullptr;
}

TEST(ClientConnection, JoinsGetsCatalogueAndMeshesThenHitsTheCache) {
  auto server = start_server();
  ASSERT_TRUE(server);
  auto cache = std::make_shared<client::MeshCache>();
  auto a = join(*server, {.name = "a"}, cache);
  ASSERT_TRUE(a);
  auto& s = a->session();
  EXPECT_TRUE(s.streaming());
  EXPECT_NE(s.client_id(), 0u);
  ASSERT_TRUE(s.find_model("floor"));
  ASSERT_TRUE(s.find_model("ball"));
  for (const auto& [id, m] : s.models()) EXPECT_TRUE(m.mesh) << m.name;
  EXPECT_GE(s.stats().mesh_requests, 1u);
  EXPECT_GE(s.stats().meshes_received, 3u);
  // Our own avatar is in the catalogue (ids from Welcome).
  EXPECT_TRUE(s.models().contains(s.avatar_ids()[0]));

  auto b = join(*server, {.name = "b"}, cache);
  ASSERT_TRUE(b);
  EXPECT_EQ(b->session().stats().mesh_requests, 0u) << "every mesh was in the cache";
  EXPECT_GT(b->session().stats().cache_hits, 0u);
  for (const auto& [id, m] : b->session().models()) EXPECT_TRUE(m.mesh) << m.name;
  // a sees b's avatar arrive.
  const auto b_head = b->session().avatar_ids()[0];
  EXPECT_TRUE(a->poll_until([&] { return a->session().models().contains(b_head); }, 3s));
  a->close();
  b->close();
}

TEST(ClientConnection, DiskCacheServesASecondProcess) {
  auto server = start_server();
  ASSERT_TRUE(server);
  const std::string dir = ::testing::TempDir() + "/vw-mesh-cache-" + std::to_string(::getpid());
  {
    auto a = join(*server, {}, std::make_shared<client::MeshCache>(dir));
    ASSERT_TRUE(a);
    EXPECT_GE(a->session().stats().meshes_received, 3u);
  }
  auto b = join(*server, {}, std::make_shared<client::MeshCache>(dir));  // a fresh memory cache
  ASSERT_TRUE(b);
  EXPECT_EQ(b->session().stats().mesh_requests, 0u);
}

TEST(ClientConnection, FallingBallDescendsInInterpolatedPoses) {
  auto server = start_server();
  ASSERT_TRUE(server);
  auto c = join(*server);
  ASSERT_TRUE(c);
  auto& s = c->session();
  const auto ball = *s.find_model("ball");
  ASSERT_TRUE(c->poll_until([&] { return s.buffer().newest_tick().has_value(); }, 3s));
  c->poll(200ms);
  const auto p1 = s.pose_at(ball, Connection::now_us());
  ASSERT_TRUE(p1);
  c->poll(300ms);
  const auto p2 = s.pose_at(ball, Connection::now_us());
  ASSERT_TRUE(p2);
  EXPECT_LT(p2->p.y, p1->p.y - 0.1f) << "the ball falls";
  EXPECT_LT(p2->p.y, 6.0f);
  EXPECT_GT(s.stats().ticks_completed, 10u);
  EXPECT_GT(s.stats().datagrams_in, 10u);
  EXPECT_GT(s.rtt().samples(), 0u);
  EXPECT_GT(s.stats().pose_age.count(), 0u);
  // poses_at() covers every model.
  EXPECT_EQ(s.poses_at(Connection::now_us()).size(), s.models().size());
}

TEST(ClientConnection, MatricesForOwnHeadEqualViewChain) {
  auto server = start_server();
  ASSERT_TRUE(server);
  auto c = join(*server);
  ASSERT_TRUE(c);
  auto& s = c->session();
  const Pose head = *look_at_pose({0.5f, 1.6f, 2}, {0, 1, -2}, {0, 1, 0});
  s.set_head(head);
  const auto& d = s.options().display;
  const Frustum fr = *client::frustum_of(d);
  for (auto conv : {Convention::Book, Convention::OpenGL, Convention::Vulkan}) {
    const ViewChain want = vw::view_chain(head, fr, d.width, d.height, d.ipd, conv);
    const ViewChain got = *s.view_chain(conv);
    EXPECT_EQ(got.eye, want.eye);
    EXPECT_EQ(got.canonical, want.canonical);
    EXPECT_EQ(got.viewport, want.viewport);
    EXPECT_EQ(got.left_chain(), want.left_chain());
    EXPECT_EQ(got.right_chain(), want.right_chain());
  }
}

TEST(ClientConnection, RenderedViewHasFloorBelowAndSkyAbove) {
  auto server = start_server();
  ASSERT_TRUE(server);
  ClientOptions o;
  o.display.width = 160;
  o.display.height = 90;
  auto c = join(*server, o);
  ASSERT_TRUE(c);
  auto& s = c->session();
  s.set_head(*look_at_pose({-0.5f, 1.7f, 3}, {-0.5f, 1.2f, -2}, {0, 1, 0}));
  c->poll(200ms);
  const auto img = client::render(s.drawables(Connection::now_us()), *s.viewer());
  const client::RenderOptions ro;
  for (int col : {20, 80, 140}) {
    EXPECT_NE(img.at(col, 89), ro.background) << "floor at the bottom, column " << col;
  }
  // Sky above on the left and in the middle; the wall at x = 1 rises on the right.
  EXPECT_EQ(img.at(20, 0), ro.background);
  EXPECT_EQ(img.at(80, 0), ro.background);
  EXPECT_NE(img.at(159, 30), ro.background) << "the wall";
}

TEST(ClientConnection, TcpOnlyStreamsOverTcp) {
  auto server = start_server();
  ASSERT_TRUE(server);
  auto c = join(*server, {.name = "tcp", .tcp_only = true});
  ASSERT_TRUE(c);
  auto& s = c->session();
  EXPECT_TRUE(s.tcp_only());
  ASSERT_TRUE(c->poll_until([&] { return s.stats().ticks_completed > 10; }, 3s));
  EXPECT_EQ(s.stats().datagrams_in, 0u);
  EXPECT_EQ(s.stats().datagrams_out, 0u);
  EXPECT_GT(s.rtt().samples(), 0u);
  const auto ball = *s.find_model("ball");
  c->poll(300ms);
  EXPECT_LT(s.pose_at(ball, Connection::now_us())->p.y, 6.0f);
}

TEST(ClientConnection, InputsMoveOurAvatarAndOthersSeeIt) {
  auto server = start_server();
  ASSERT_TRUE(server);
  auto a = join(*server, {.name = "mover"});
  auto b = join(*server, {.name = "watcher"});
  ASSERT_TRUE(a && b);
  const Pose spawn = a->session().spawn();
  const auto head = a->session().avatar_ids()[0];
  // Scripted walk, then check b sees a's head off the spawn.
  a->session().set_pose_source(std::make_shared<client::ScriptedMotion>(spawn, 3, 0.4f));
  const auto deadline = std::chrono::steady_clock::now() + 4s;
  bool moved = false;
  while (!moved && std::chrono::steady_clock::now() < deadline) {
    a->poll(20ms);
    b->poll(20ms);
    auto p = b->session().latest_pose(head);
    moved = p && glm::length(p->p - spawn.p) > 0.1f;
  }
  EXPECT_TRUE(moved);
  EXPECT_GT(a->session().stats().inputs_sent, 10u);
}

TEST(ClientConnection, TooFastHeadIsCorrected) {
  auto server = start_server();
  ASSERT_TRUE(server);
  auto c = join(*server);
  ASSERT_TRUE(c);
  auto& s = c->session();
  const Pose spawn = s.spawn();
  s.set_head(Pose::translation(spawn.p + Vec3(-3, 0, 0)));  // 3 m in one input: too fast
  ASSERT_TRUE(c->poll_until([&] { return s.stats().corrections > 0; }, 3s));
  bool event = false;
  for (const auto& e : s.take_events()) event = event || e.kind == client::EventKind::Corrected;
  EXPECT_TRUE(event);
  EXPECT_LT(glm::length(s.avatar_pose().head.p - spawn.p), 1.0f) << "the server's pose applied";
}

TEST(ClientConnection, RefusedCommandsComeBackTypedWithTheirSequence) {
  auto server = start_server();
  ASSERT_TRUE(server);
  auto c = join(*server);
  ASSERT_TRUE(c);
  auto& s = c->session();
  const auto now = [] {
    return std::chrono::duration_cast<std::chrono::microseconds>(
               std::chrono::steady_clock::now().time_since_epoch())
        .count();
  };
  // Our own head is kinematic: not a body to grab. Nothing is held: nothing to release.
  ASSERT_TRUE(s.grab(proto::Hand::Right, s.avatar_ids()[0], now()));
  const std::uint32_t grab_seq = s.last_command_sequence();
  ASSERT_TRUE(s.release(proto::Hand::Left, Vec3(0), now()));
  const std::uint32_t release_seq = s.last_command_sequence();
  std::vector<client::CommandResult> got;
  ASSERT_TRUE(c->poll_until(
      [&] {
        for (auto& r : s.take_command_results()) got.push_back(std::move(r));
        return got.size() >= 2;
      },
      3s));
  ASSERT_EQ(got.size(), 2u);
  EXPECT_EQ(got[0].sequence, grab_seq);
  EXPECT_EQ(got[0].kind, proto::CommandKind::Grab);
  EXPECT_EQ(got[0].code, proto::CommandCode::NotDynamic) << got[0].reason;
  EXPECT_EQ(got[0].target, s.avatar_ids()[0]);
  EXPECT_EQ(got[1].sequence, release_seq);
  EXPECT_EQ(got[1].code, proto::CommandCode::HandEmpty) << got[1].reason;
  EXPECT_EQ(s.stats().commands_refused, 2u);
  EXPECT_EQ(s.stats().errors, 0u);  // a refusal is not an Error
  bool event = false;
  for (const auto& e : s.take_events())
    event = event || e.kind == client::EventKind::CommandRefused;
  EXPECT_TRUE(event);
}

TEST(ClientConnection, RefusedConnectionSaysSo) {
  std::uint16_t port;
  {
    auto server = start_server();
    ASSERT_TRUE(server);
    port = server->tcp_port();
  }  // stopped: nothing listens there now
  ClientOptions o;
  o.handshake_timeout_us = 2'000'000;
  const auto t0 = std::chrono::steady_clock::now();
  auto c = Connection::connect({"127.0.0.1", port}, o);
  ASSERT_FALSE(c);
  EXPECT_NE(c.error().message.find("cannot connect to 127.0.0.1:"), std::string::npos)
      << c.error().message;
  EXPECT_LT(std::chrono::steady_clock::now() - t0, 3s);
}

TEST(ClientConnection, ServerStopSaysDisconnectedWithReason) {
  auto server = start_server();
  ASSERT_TRUE(server);
  auto c = join(*server);
  ASSERT_TRUE(c);
  server->stop();
  ASSERT_TRUE(c->poll_until([&] { return c->session().closed(); }, 5s));
  EXPECT_FALSE(c->session().close_reason().empty());
  bool disconnected = false;
  for (const auto& e : c->session().take_events()) {
    disconnected = disconnected || e.kind == client::EventKind::Disconnected;
  }
  EXPECT_TRUE(disconnected);
}

// ---- the pure core ----

std::vector<std::uint8_t> framed(const std::vector<std::uint8_t>& env) {
  return *net::frame(env, net::kMaxMeshesFrameBytes);
}

TEST(ClientSession, HelloFirstThenFatalErrorClosesWithTheServersReason) {
  client::ClientSession s({.name = "old"});
  s.on_connected(1000);
  const auto out = s.take_tcp_bytes();
  ASSERT_GT(out.size(), 4u);
  auto env = net::open_message(std::span(out).subspan(4));
  ASSERT_TRUE(env);
  EXPECT_EQ((*env)->message_type(), proto::Message::Hello);
  EXPECT_EQ((*env)->message_as_Hello()->client_name()->str(), "old");
  EXPECT_EQ(s.state(), client::SessionState::AwaitWelcome);
  s.on_tcp_bytes(
      framed(net::build_error(proto::ErrorCode::BadVersion, "protocol version 2 is not 1", true)),
      2000);
  EXPECT_TRUE(s.closed());
  EXPECT_EQ(s.close_code(), proto::ErrorCode::BadVersion);
  EXPECT_NE(s.close_reason().find("BadVersion"), std::string::npos) << s.close_reason();
  EXPECT_NE(s.close_reason().find("protocol version 2 is not 1"), std::string::npos);
}

TEST(ClientSession, WelcomeWithAnotherVersionIsRefused) {
  client::ClientSession s;
  s.on_connected(0);
  net::WelcomeInfo w;  // a version 1 server: its Welcome comes first, in the clear
  w.protocol_version = 1;
  w.client_id = 5;
  s.on_tcp_bytes(framed(net::build_welcome(w)), 10);
  EXPECT_TRUE(s.closed());
  EXPECT_EQ(s.close_code(), proto::ErrorCode::BadVersion);
}

TEST(ClientSession, HandshakeTimesOut) {
  ClientOptions o;
  o.handshake_timeout_us = 1000;
  client::ClientSession s(o);
  s.on_connected(0);
  s.advance(500);
  EXPECT_FALSE(s.closed());
  s.advance(2000);
  EXPECT_TRUE(s.closed());
  EXPECT_EQ(s.close_code(), proto::ErrorCode::Timeout);
}

TEST(ClientSession, GarbageFrameClosesTheSession) {
  client::ClientSession s;
  s.on_connected(0);
  const std::vector<std::uint8_t> zero_length{0, 0, 0, 0};
  s.on_tcp_bytes(zero_length, 1);
  EXPECT_TRUE(s.closed());
  EXPECT_NE(s.close_reason().find("bad frame"), std::string::npos);
}

TEST(ClientMotion, TraceParsesInterpolatesAndNamesBadLines) {
  auto t = client::TraceMotion::parse(
      "{\"t\":0,\"head\":[1,0,0,0,0,1.7,0]}\n"
      "{\"t\":1,\"head\":[1,0,0,0,1,1.7,0],\"right\":[1,0,0,0,1.2,1.2,-0.3]}\n");
  ASSERT_TRUE(t) << t.error().message;
  const auto mid = (*t)->sample(0.5);
  EXPECT_NEAR(mid.head.p.x, 0.5f, 1e-5f);
  EXPECT_NEAR(mid.head.p.y, 1.7f, 1e-5f);
  auto bad = client::TraceMotion::parse("{\"t\":0,\"head\":[1,0,0,0,0,1.7,0]}\n{\"t\":1}\n", "x");
  ASSERT_FALSE(bad);
  EXPECT_NE(bad.error().message.find("x line 2"), std::string::npos) << bad.error().message;
}

TEST(ClientMotion, ScriptedMotionStartsAtSpawnAndStaysSlow) {
  const Pose spawn = Pose::translation({2, 1.7f, -1});
  client::ScriptedMotion m(spawn, 42);
  const auto a0 = m.sample(0);
  EXPECT_LT(glm::length(a0.head.p - spawn.p), 1e-5f);
  const auto sp = client::spawn_avatar(spawn);
  EXPECT_LT(glm::length(a0.right.p - sp.right.p), 1e-5f);
  EXPECT_LT(glm::length(a0.left.p - sp.left.p), 1e-5f);
  for (int i = 0; i < 600; ++i) {
    const auto p = m.sample(i / 60.0), q = m.sample((i + 1) / 60.0);
    EXPECT_LT(glm::length(q.head.p - p.head.p) * 60, 2.0f);
    EXPECT_LT(glm::length(q.right.p - q.head.p), 1.2f);
  }
}

TEST(ClientStats, AgeHistogramPercentiles) {
  client::AgeHistogram h;
  for (int i = 1; i <= 100; ++i) h.add(i * 0.1);  // 0.1 .. 10 ms
  EXPECT_EQ(h.count(), 100u);
  EXPECT_NEAR(h.percentile(50), 5.0, 0.06);
  EXPECT_NEAR(h.percentile(99), 9.9, 0.06);
  h.add(5000);
  EXPECT_EQ(h.max_ms(), 5000);
}

// An overloaded run's ages of seconds: each percentile reads its own bucket, not the maximum (the
// overflow bucket began at 1050 ms and made p50 = p99 = the single worst age).
TEST(ClientStats, AgeHistogramPercentilesOfSeconds) {
  client::AgeHistogram h;
  for (int i = 1; i <= 100; ++i) h.add(1000.0 + 100.0 * i);  // 1.1 .. 11 s
  h.add(34000);
  EXPECT_NEAR(h.percentile(50), 6100, 100);
  EXPECT_NEAR(h.percentile(99), 11000, 100);
  EXPECT_EQ(h.percentile(100), 34000);
  h.add(100000);  // past the last bucket
  EXPECT_EQ(h.percentile(100), 100000);
  EXPECT_NEAR(h.percentile(50), 6100, 100);
}

// ---- the executables ----

TEST(ClientCli, ConnectPrintsStatusLines) {
  auto server = start_server();
  ASSERT_TRUE(server);
  const auto r = vwtest::run(VWCLIENT_PATH,
                             "connect --server 127.0.0.1:" + std::to_string(server->tcp_port()) +
                                 " --duration 2.5 --name cli");
  EXPECT_EQ(r.status, 0) << r.err;
  std::size_t lines = 0;
  for (std::size_t p = r.out.find("status: rtt"); p != std::string::npos;
       p = r.out.find("status: rtt", p + 1)) {
    ++lines;
  }
  EXPECT_GE(lines, 2u) << r.out;
  EXPECT_NE(r.out.find("snapshots/s"), std::string::npos);
}

TEST(ClientCli, ConnectDumpPrintsJsonLines) {
  auto server = start_server();
  ASSERT_TRUE(server);
  const auto r = vwtest::run(
      VWCLIENT_PATH,
      "connect --server 127.0.0.1:" + std::to_string(server->tcp_port()) + " --duration 1 --dump");
  EXPECT_EQ(r.status, 0) << r.err;
  const auto first = r.out.substr(0, r.out.find('\n'));
  const auto j = nlohmann::json::parse(first, nullptr, false);
  ASSERT_FALSE(j.is_discarded()) << first;
  EXPECT_TRUE(j.contains("model_id"));
  EXPECT_EQ(j["pose"].size(), 7u);
}

TEST(ClientCli, RenderWritesAPngThatLoads) {
  auto server = start_server();
  ASSERT_TRUE(server);
  const std::string out =
      ::testing::TempDir() + "/vw-render-" + std::to_string(::getpid()) + ".png";
  const auto r = vwtest::run(
      VWCLIENT_PATH, "render --server 127.0.0.1:" + std::to_string(server->tcp_port()) + " --out " +
                         out + " --stereo --width 120 --height 80 --at 0.3");
  ASSERT_EQ(r.status, 0) << r.err;
  int w = 0, h = 0, n = 0;
  unsigned char* px = stbi_load(out.c_str(), &w, &h, &n, 4);
  ASSERT_NE(px, nullptr);
  EXPECT_EQ(w, 240);
  EXPECT_EQ(h, 80);
  // Bottom row: floor, not sky.
  const unsigned char* bottom = px + (static_cast<std::size_t>(h - 1) * w + 60) * 4;
  EXPECT_FALSE(bottom[0] == 135 && bottom[1] == 206 && bottom[2] == 235);
  stbi_image_free(px);
  std::remove(out.c_str());
}

TEST(ClientCli, BadArgumentsNameTheFlag) {
  auto r = vwtest::run(VWCLIENT_PATH, "connect --server localhost:notaport --duration 1");
  EXPECT_NE(r.status, 0);
  EXPECT_NE(r.err.find("--server"), std::string::npos) << r.err;
  r = vwtest::run(VWCLIENT_PATH, "render --server 127.0.0.1:1 --out /tmp/x.png --width -3");
  EXPECT_NE(r.status, 0);
  EXPECT_NE(r.err.find("--width"), std::string::npos) << r.err;
  r = vwtest::run(VWBOTS_PATH, "--bots 0 --duration 1");
  EXPECT_EQ(r.status, 2);
  EXPECT_NE(r.err.find("--bots"), std::string::npos) << r.err;
  r = vwtest::run(VWBOTS_PATH, "--bots 2 --duration 1 --rate 500");
  EXPECT_EQ(r.status, 2);
  EXPECT_NE(r.err.find("--rate"), std::string::npos) << r.err;
}

TEST(ClientBots, FiveBotsJoinAndReport) {
  auto server = start_server();
  ASSERT_TRUE(server);
  const std::string report =
      ::testing::TempDir() + "/vw-bots-" + std::to_string(::getpid()) + ".json";
  const auto r =
      vwtest::run(VWBOTS_PATH, "--server 127.0.0.1:" + std::to_string(server->tcp_port()) +
                                   " --bots 5 --duration 3 --max-drops 0 --report " + report);
  EXPECT_EQ(r.status, 0) << r.out << r.err;
  const auto j = nlohmann::json::parse(vwtest::read_file(report), nullptr, false);
  ASSERT_FALSE(j.is_discarded());
  for (const char* k :
       {"bots", "joined", "dropped", "failed", "snapshots_per_s", "pose_age_ms", "kbps_down",
        "kbps_up", "corrections", "errors", "violations", "passed", "per_bot"}) {
    EXPECT_TRUE(j.contains(k)) << k;
  }
  EXPECT_EQ(j["joined"], 5);
  EXPECT_EQ(j["dropped"], 0);
  EXPECT_EQ(j["failed"], 0);
  EXPECT_GT(j["snapshots_per_s"]["min"].get<double>(), 10.0);
  EXPECT_GT(j["pose_age_ms"]["samples"].get<double>(), 0);
  EXPECT_EQ(j["per_bot"].size(), 5u);
  EXPECT_TRUE(j["passed"].get<bool>());
  std::remove(report.c_str());
}

TEST(ClientBots, UnmeetableThresholdFailsAndSaysWhich) {
  auto server = start_server();
  ASSERT_TRUE(server);
  const auto r =
      vwtest::run(VWBOTS_PATH, "--server 127.0.0.1:" + std::to_string(server->tcp_port()) +
                                   " --bots 2 --duration 1.5 --min-snapshot-rate 1000");
  EXPECT_EQ(r.status, 1) << r.out << r.err;
  EXPECT_NE(r.out.find("threshold broken: --min-snapshot-rate"), std::string::npos) << r.out;
}

}  // namespace
