// The server end to end over loopback (127.0.0.1, ephemeral ports): in-process on its own
// threads, and the vwserver binary as a child process for signals and flags. Every wait is
// bounded in time.
#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <random>
#include <regex>
#include <string>
#include <thread>
#include <vector>

#include <gtest/gtest.h>

#include "test_server_world.hpp"

#include "cli_runner.hpp"
#include "server_harness.hpp"
#include "server_process.hpp"
#include "vw/geometry/primitives.hpp"
#include "vw/server/server.hpp"

#include <spdlog/spdlog.h>

namespace {

using namespace vw;
using namespace vwtest;
using M = proto::Message;

using vwtest::start_server;

// The poses of the spawn, moved by d.
server::AvatarPoses moved(const Pose& spawn, const Vec3& d) {
  server::AvatarPoses p = server::spawn_poses(spawn);
  p.head.p += d;
  p.left.p += d;
  p.right.p += d;
  return p;
}

TEST(ServerE2E, JoinCatalogueAndABallFallsToRest) {
  auto server = start_server();
  ASSERT_TRUE(server);
  TestClient c(server->tcp_port());
  ASSERT_TRUE(c.connected());
  ASSERT_TRUE(c.join("watcher"));
  const auto ball = c.find("ball");
  ASSERT_TRUE(ball);
  EXPECT_TRUE(c.find("floor"));
  EXPECT_TRUE(c.catalogue().contains(c.avatar()[0]));

  float highest = -1, last = -1;
  int still = 0;
  const auto deadline = std::chrono::steady_clock::now() + 6s;
  while (std::chrono::steady_clock::now() < deadline && still < 30) {
    c.poll(20ms);
    if (auto p = c.pose(*ball)) {
      highest = std::max(highest, p->p.y);
      still = std::fabs(p->p.y - last) < 1e-4f ? still + 1 : 0;
      last = p->p.y;
    }
  }
  EXPECT_GT(highest, 1.0f) << "the client should see the ball high up, then falling";
  EXPECT_NEAR(last, 0.2f, 0.03f) << "the ball should rest on the floor (radius 0.2)";
  EXPECT_GE(still, 30) << "the ball should come to rest";
  EXPECT_GT(c.datagram_snapshots(), 0u);
  EXPECT_GT(server->stats().core.snapshot_parts, 0u);
}

TEST(ServerE2E, TwoClientsSeeEachOthersHeadsMove) {
  auto server = start_server();
  ASSERT_TRUE(server);
  TestClient a(server->tcp_port()), b(server->tcp_port());
  ASSERT_TRUE(a.join("a"));
  ASSERT_TRUE(b.join("b"));
  const std::uint64_t a_head = a.avatar()[0], b_head = b.avatar()[0];
  // a learns of b's avatar from a catalogue update.
  ASSERT_TRUE(a.poll_until([&] { return a.catalogue().contains(b_head); }, 3s));
  ASSERT_TRUE(b.catalogue().contains(a_head));
  // Each raises its head by 0.3 m, at 1.5 m/s.
  for (int i = 1; i <= 10; ++i) {
    const auto pa = moved(a.spawn(), {0, 0.03f * static_cast<float>(i), 0});
    const auto pb = moved(b.spawn(), {0, 0.03f * static_cast<float>(i), 0});
    a.send_input(pa.head, pa.left, pa.right);
    b.send_input(pb.head, pb.left, pb.right);
    a.poll(20ms);
    b.poll(20ms);
  }
  auto high = [](const TestClient& c, std::uint64_t id, float y) {
    auto p = c.pose(id);
    return p && std::fabs(p->p.y - y) < 0.005f;
  };
  EXPECT_TRUE(b.poll_until([&] { return high(b, a_head, a.spawn().p.y + 0.3f); }, 3s));
  EXPECT_TRUE(a.poll_until([&] { return high(a, b_head, b.spawn().p.y + 0.3f); }, 3s));
  EXPECT_FALSE(a.wait_for(M::Correction, 10ms));
  EXPECT_EQ(server->stats().core.corrections, 0u);
}

TEST(ServerE2E, AMoveThroughAWallIsCorrected) {
  auto server = start_server();
  ASSERT_TRUE(server);
  TestClient c(server->tcp_port());
  ASSERT_TRUE(c.join("ghost"));
  c.poll(300ms);  // time enough for 1.5 m at 5 m/s
  const auto through = moved(c.spawn(), {1.5f, 0, 0});
  c.send_input(through.head, through.left, through.right);
  auto corr = c.wait_for(M::Correction, 3s);
  ASSERT_TRUE(corr);
  const auto* m = corr->envelope()->message_as_Correction();
  EXPECT_NE(m->reason()->str().find("passes through 'wall'"), std::string::npos)
      << m->reason()->str();
  EXPECT_NEAR(m->head()->p().x(), c.spawn().p.x, 1e-5f);
  // What others see (and what the client's own snapshots say) is the accepted head.
  c.poll(100ms);
  ASSERT_TRUE(c.pose(c.avatar()[0]));
  EXPECT_LT(c.pose(c.avatar()[0])->p.x, 0.9f);
  EXPECT_FALSE(c.closed());
}

TEST(ServerE2E, TcpOnlyClientGetsSnapshotsOverTcp) {
  auto server = start_server();
  ASSERT_TRUE(server);
  TestClient c(server->tcp_port());
  ASSERT_TRUE(c.join("tunnel", /*tcp_only=*/true));
  EXPECT_TRUE(c.poll_until([&] { return c.snapshots_completed() > 20; }, 3s));
  EXPECT_EQ(c.datagram_snapshots(), 0u);
  // Ping over TCP is answered.
  c.send(net::build_ping({.client_time_us = 99}));
  auto pong = c.wait_for(M::Pong, 2s);
  ASSERT_TRUE(pong);
  EXPECT_EQ(pong->envelope()->message_as_Pong()->client_time_us(), 99u);
}

// The victim keeps receiving snapshots while an attacker does its worst.
class Victim {
 public:
  explicit Victim(std::uint16_t port) : c(port) { ok = c.join("victim"); }
  ::testing::AssertionResult still_served() {
    const auto before = c.snapshots_completed();
    if (!c.poll_until([&] { return c.snapshots_completed() >= before + 5; }, 3s)) {
      return ::testing::AssertionFailure() << "snapshots stopped (" << before << ")";
    }
    if (c.closed()) return ::testing::AssertionFailure() << "victim disconnected";
    return ::testing::AssertionSuccess();
  }
  TestClient c;
  bool ok = false;
};

std::vector<std::uint8_t> random_bytes(std::mt19937& rng, std::size_t n) {
  std::vector<std::uint8_t> v(n);
  for (auto& b : v) b = static_cast<std::uint8_t>(rng());
  return v;
}

std::vector<std::uint8_t> header(std::uint32_t len) {
  return {std::uint8_t(len), std::uint8_t(len >> 8), std::uint8_t(len >> 16),
          std::uint8_t(len >> 24)};
}

// An attacker's connection is closed after an Error with `code` (or, for None, just closed).
::testing::AssertionResult dropped_with(TestClient& attacker, proto::ErrorCode code) {
  auto err = attacker.wait_for(M::Error, 3s);
  if (code != proto::ErrorCode::None) {
    if (!err) return ::testing::AssertionFailure() << "no Error received";
    if (err->envelope()->message_as_Error()->code() != code) {
      return ::testing::AssertionFailure()
             << "Error code "
             << proto::EnumNameErrorCode(err->envelope()->message_as_Error()->code())
             << ", expected " << proto::EnumNameErrorCode(code) << ": "
             << err->envelope()->message_as_Error()->reason()->str();
    }
  }
  if (!attacker.wait_closed(5s)) return ::testing::AssertionFailure() << "not closed";
  return ::testing::AssertionSuccess();
}

TEST(ServerE2E, HostileFramesCloseOnlyTheOffender) {
  auto server = start_server();
  ASSERT_TRUE(server);
  Victim v(server->tcp_port());
  ASSERT_TRUE(v.ok);
  ASSERT_TRUE(v.still_served());
  std::mt19937 rng(1234);

  {  // a truncated envelope: a valid length, half a Hello
    TestClient x(server->tcp_port());
    auto hello = net::build_hello({.client_name = "half"});
    hello.resize(hello.size() / 2);
    auto frame = header(static_cast<std::uint32_t>(hello.size()));
    frame.insert(frame.end(), hello.begin(), hello.end());
    x.send_bytes(frame);
    EXPECT_TRUE(dropped_with(x, proto::ErrorCode::Malformed));
  }
  EXPECT_TRUE(v.still_served());
  {  // an oversized frame: 10 MiB announced
    TestClient x(server->tcp_port());
    x.send_bytes(header(10u << 20));
    EXPECT_TRUE(dropped_with(x, proto::ErrorCode::TooLarge));
  }
  EXPECT_TRUE(v.still_served());
  {  // the wrong protocol version
    TestClient x(server->tcp_port());
    x.send(net::build_hello({.protocol_version = 99, .client_name = "future"}));
    EXPECT_TRUE(dropped_with(x, proto::ErrorCode::BadVersion));
  }
  EXPECT_TRUE(v.still_served());
  for (int i = 0; i < 5; ++i) {  // random frames, well framed
    TestClient x(server->tcp_port());
    x.send(random_bytes(rng, 1 + rng() % 1000));
    EXPECT_TRUE(dropped_with(x, proto::ErrorCode::Malformed)) << i;
  }
  EXPECT_TRUE(v.still_served());
  {  // a random stream
    TestClient x(server->tcp_port());
    x.send_bytes(random_bytes(rng, 4096));
    EXPECT_TRUE(dropped_with(x, proto::ErrorCode::None));
  }
  {  // random frames after a good Hello
    TestClient x(server->tcp_port());
    ASSERT_TRUE(x.join("turncoat"));
    x.send(random_bytes(rng, 300));
    EXPECT_TRUE(dropped_with(x, proto::ErrorCode::Malformed));
  }
  {  // a truncated frame, then the attacker goes away
    auto x = std::make_unique<TestClient>(server->tcp_port());
    auto frame = header(100);
    frame.resize(14);
    x->send_bytes(frame);
    x->poll(50ms);
    x.reset();
  }
  {  // a flood of frames from a joined client
    TestClient x(server->tcp_port());
    ASSERT_TRUE(x.join("flooder"));
    std::vector<std::uint8_t> burst;
    const auto ping = net::build_ping({.client_time_us = 1});
    for (int i = 0; i < 3000; ++i) {
      const auto f = x.channel().frame(ping);
      burst.insert(burst.end(), f.begin(), f.end());
    }
    x.send_bytes(burst);
    EXPECT_TRUE(dropped_with(x, proto::ErrorCode::RateLimited));
  }
  EXPECT_TRUE(v.still_served());
  // Everyone but the victim is gone (the truncated one on its own close).
  EXPECT_TRUE(v.c.poll_until([&] { return server->stats().clients == 1; }, 3s));
  EXPECT_TRUE(v.c.poll_until([&] { return server->stats().connections == 1; }, 5s));
  EXPECT_GE(server->stats().core.dropped, 10u);
}

TEST(ServerE2E, HostileDatagramsAreDroppedAndCounted) {
  auto server = start_server();
  ASSERT_TRUE(server);
  Victim v(server->tcp_port());
  ASSERT_TRUE(v.ok);
  ASSERT_TRUE(v.still_served());
  std::mt19937 rng(99);
  const auto rejected_before = server->stats().datagrams_rejected;

  TestClient x(server->tcp_port());
  x.set_server_udp_port(server->udp_port());
  for (int i = 0; i < 100; ++i) x.send_raw_datagram(random_bytes(rng, 1 + rng() % 1100));
  x.send_raw_datagram(random_bytes(rng, 2000));  // over the datagram limit
  // The victim's id with a wrong key, truncated seals, and a replay of a real datagram.
  auto forged = net::seal(net::SessionKey::random(), net::Direction::ClientToServer,
                          v.c.client_id(), 1000, net::build_ping({}));
  ASSERT_TRUE(forged);
  x.send_raw_datagram(*forged);
  const auto real = v.c.seal(net::build_ping({.client_time_us = 5}));
  v.c.send_raw_datagram(real);
  x.send_raw_datagram(real);  // replayed, from another address
  for (std::size_t cut = 1; cut < real.size(); cut += 7) {
    x.send_raw_datagram(std::span<const std::uint8_t>(real.data(), cut));
  }
  EXPECT_TRUE(v.still_served());
  EXPECT_TRUE(v.c.poll_until(
      [&] { return server->stats().datagrams_rejected >= rejected_before + 100; }, 3s))
      << server->stats().datagrams_rejected;
  const auto& faults = server->stats().core.datagram_faults;
  EXPECT_GE(faults[std::size_t(net::DatagramFault::Replayed)], 1u);
  EXPECT_GE(faults[std::size_t(net::DatagramFault::BadTag)], 1u);
  // The victim's endpoint was not hijacked by the replay: snapshots still reach it.
  EXPECT_TRUE(v.still_served());

  // A joined client flooding authenticated datagrams is dropped.
  TestClient f(server->tcp_port());
  ASSERT_TRUE(f.join("udp-flooder"));
  // In bursts, for at most 5 s: a loaded machine's kernel may drop part of one big burst
  // before the server reads it, and the flood must still be seen as one.
  const auto flood_end = std::chrono::steady_clock::now() + 5s;
  while (!f.closed() && std::chrono::steady_clock::now() < flood_end) {
    for (int i = 0; i < 300; ++i) f.send_udp(net::build_ping({.client_time_us = 1}));
    f.poll_until([&] { return f.closed(); }, 20ms);
  }
  EXPECT_TRUE(dropped_with(f, proto::ErrorCode::RateLimited));
  EXPECT_TRUE(v.still_served());
}

TEST(ServerE2E, SilentClientTimesOut) {
  server::ServerConfig config;
  config.timeout = 1.0;
  auto server = start_server(config);
  ASSERT_TRUE(server);
  TestClient c(server->tcp_port());
  ASSERT_TRUE(c.join("sleeper"));
  // The harness acks snapshots over UDP, which counts as traffic; stop that by never polling
  // (the server hears nothing) and then check what arrived.
  std::this_thread::sleep_for(1500ms);
  auto err = c.wait_for(M::Error, 3s);
  ASSERT_TRUE(err);
  EXPECT_EQ(err->envelope()->message_as_Error()->code(), proto::ErrorCode::Timeout);
  EXPECT_TRUE(c.wait_closed(5s));
}

// ---- the vwserver binary ----

using Child = vwtest::ServerProcess;

TEST(ServerE2E, SigtermSaysByeAndExitsZero) {
  Child child;
  ASSERT_TRUE(
      child.start({"--tcp-port", "0", "--udp-port", "0", "--stats-interval", "0", "--no-db"}));
  auto m = child.wait_line(std::regex(R"(TCP 127\.0\.0\.1:(\d+))"), 20s);
  ASSERT_TRUE(m) << child.text;
  const auto port = static_cast<std::uint16_t>(std::stoi((*m)[1].str()));
  TestClient a(port), b(port);
  ASSERT_TRUE(a.join("a"));
  ASSERT_TRUE(b.join("b", /*tcp_only=*/true));
  EXPECT_GT(a.catalogue().size(), 50u);  // the default world
  a.poll(100ms);
  ASSERT_EQ(kill(child.pid, SIGTERM), 0);
  for (TestClient* c : {&a, &b}) {
    auto bye = c->wait_for(M::Bye, 5s);
    // A sealed frame that does not open ends the stream for good (FrameOpener): say so.
    ASSERT_TRUE(bye) << "sealed frames that did not open: " << c->unauthentic_frames();
    EXPECT_NE(bye->envelope()->message_as_Bye()->reason()->str().find("shutting down"),
              std::string::npos);
    EXPECT_TRUE(c->wait_closed(5s));
  }
  EXPECT_EQ(child.wait_exit(10s), 0) << child.text;
}

TEST(ServerE2E, StartsOnAWorldFileAndStopsOnSigint) {
  Child child;
  ASSERT_TRUE(child.start({"--world", std::string(VW_TEST_DATA) + "/worlds/room.json", "--tcp-port",
                           "0", "--tcp-only", "--tick-rate", "90", "--no-db"}));
  auto m = child.wait_line(std::regex(R"(TCP 127\.0\.0\.1:(\d+), TCP only)"), 20s);
  ASSERT_TRUE(m) << child.text;
  TestClient c(static_cast<std::uint16_t>(std::stoi((*m)[1].str())));
  ASSERT_TRUE(c.join("visitor"));
  EXPECT_TRUE(c.find("crate_1"));
  EXPECT_TRUE(c.poll_until([&] { return c.snapshots_completed() > 5; }, 3s))
      << "sealed frames that did not open: " << c.unauthentic_frames();
  ASSERT_EQ(kill(child.pid, SIGINT), 0);
  EXPECT_TRUE(c.wait_for(M::Bye, 5s))
      << "sealed frames that did not open: " << c.unauthentic_frames();
  EXPECT_EQ(child.wait_exit(10s), 0) << child.text;
}

TEST(ServerE2E, BadFlagsNameTheFlag) {
  struct Case {
    const char* args;
    const char* expect;
  } cases[] = {{"--tick-rate 10", "--tick-rate"},   {"--tick-rate fast", "--tick-rate"},
               {"--tcp-port 70000", "--tcp-port"},  {"--max-clients 0", "--max-clients"},
               {"--log-level loud", "--log-level"}, {"--world /nonexistent/world.json", "--world"},
               {"--frobnicate", "--frobnicate"}};
  for (const Case& c : cases) {
    const RunResult r = run(VWSERVER_PATH, c.args);
    EXPECT_NE(r.status, 0) << c.args;
    EXPECT_NE(r.err.find(c.expect), std::string::npos) << c.args << ": " << r.err;
  }
  const RunResult help = run(VWSERVER_PATH, "--help");
  EXPECT_EQ(help.status, 0);
  EXPECT_NE(help.out.find("--tcp-only"), std::string::npos);
}

TEST(ServerE2E, APortInUseIsAClearError) {
  auto server = start_server();
  ASSERT_TRUE(server);
  const RunResult r = run(
      VWSERVER_PATH, "--tcp-port " + std::to_string(server->tcp_port()) + " --udp-port 0 --no-db");
  EXPECT_EQ(r.status, 1);
  EXPECT_NE((r.out + r.err).find(std::to_string(server->tcp_port())), std::string::npos)
      << r.out << r.err;
}

}  // namespace
