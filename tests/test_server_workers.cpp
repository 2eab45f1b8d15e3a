// The tick's worker pool: every task runs once, and the server's output is the same bytes for
// one thread and for two.
#include <gtest/gtest.h>

#include <atomic>
#include <cmath>
#include <map>
#include <memory>

#include <spdlog/spdlog.h>

#include "core_join.hpp"
#include "test_channel.hpp"
#include "vw/net/frames.hpp"
#include "vw/net/token.hpp"
#include "vw/server/core.hpp"
#include "vw/server/workers.hpp"
#include "vw/world/scenes.hpp"

namespace {

using namespace vw;
using namespace vw::server;

TEST(WorkerPool, RunsEveryTaskOnceWhateverTheThreadCount) {
  for (std::size_t threads : {1u, 2u, 3u}) {
    WorkerPool pool(threads);
    EXPECT_EQ(pool.threads(), threads);
    for (std::size_t count : {0u, 1u, 7u, 1000u}) {
      std::vector<std::atomic<int>> runs(count);
      pool.run(count, [&](std::size_t i) { runs[i].fetch_add(1); });
      for (std::size_t i = 0; i < count; ++i) ASSERT_EQ(runs[i].load(), 1) << threads << " " << i;
    }
  }
}

// Frames and snapshots as the clients read them: per connection, every payload opened.
class RecordingTransport : public Transport {
 public:
  void send_frame(ConnId conn, SharedBytes framed) override { out[conn].push_back(*framed); }
  void send_snapshot(ConnId conn, SharedBytes framed) override { out[conn].push_back(*framed); }
  void send_datagram(const UdpEndpoint&, std::vector<std::uint8_t>) override { ++datagrams; }
  void close(ConnId) override { ++closed; }
  std::map<ConnId, std::vector<std::vector<std::uint8_t>>> out;
  std::size_t datagrams = 0, closed = 0;
};

constexpr std::uint64_t kWallClock = 1'000'000;

// Clients with connect tokens, so that their ids (and so everything they are sent) are the same
// in every run; an open server draws random ids.
struct Tokens {
  net::AuthKey key = net::AuthKey::random();
  std::vector<net::ConnectToken> tokens;
};

// What every client read over `ticks` ticks of a pile world, with `workers` threads (0: none
// handed in): one string of plaintext per client.
std::vector<std::vector<std::uint8_t>> run_server(std::size_t workers, const Tokens& auth,
                                                  int ticks, std::size_t& snapshots) {
  const int clients = static_cast<int>(auth.tokens.size());
  World world;
  auto scene = scenes::build_pile(world, 300, 11);
  EXPECT_TRUE(scene) << scene.error().message;
  RecordingTransport transport;
  std::unique_ptr<WorkerPool> pool;
  CoreOptions opt;
  opt.config.tcp_only = true;
  opt.config.max_clients = clients + 1;
  opt.config.timeout = 3600;
  opt.auth_key = auth.key;
  opt.server_names = {"127.0.0.1:7777"};
  opt.wall_clock = [] { return kWallClock; };
  if (workers > 0) {
    pool = std::make_unique<WorkerPool>(workers);
    opt.workers = pool.get();
  }
  auto core = ServerCore::create(world, *scene, opt, transport);
  EXPECT_TRUE(core) << core.error().message;
  double now = 0;
  const double dt = 1.0 / 60;
  std::vector<vwtest::ClientChannel> channels(static_cast<std::size_t>(clients) + 1);
  std::vector<net::FrameReader> readers(static_cast<std::size_t>(clients) + 1);
  std::vector<std::vector<std::uint8_t>> read(static_cast<std::size_t>(clients) + 1);
  std::uint32_t latest = 0;
  // Everything queued to each client so far, opened in order; snapshots counted.
  auto drain = [&] {
    for (auto& [conn, frames] : transport.out) {
      const auto c = static_cast<std::size_t>(conn);
      for (const auto& f : frames) {
        EXPECT_TRUE(readers[c].feed(f));
        while (auto p = readers[c].pop()) {
          auto plain = channels[c].receive(*p);
          EXPECT_TRUE(plain) << "client " << c << ": a payload did not open";
          if (!plain) continue;
          read[c].insert(read[c].end(), plain->begin(), plain->end());
          const auto* env = proto::GetEnvelope(plain->data());
          if (env->message_type() == proto::Message::Snapshot) {
            ++snapshots;
            latest = std::max(latest, env->message_as_Snapshot()->tick());
          }
        }
      }
      frames.clear();
    }
  };
  for (int c = 1; c <= clients; ++c) {
    vwtest::connect_in_process(**core, static_cast<ConnId>(c),
                               channels[static_cast<std::size_t>(c)], now, auth.tokens[c - 1]);
    drain();
  }
  for (int i = 1; i <= ticks; ++i) {
    for (int c = 1; c <= clients; ++c) {
      net::InputInfo in;
      in.sequence = static_cast<std::uint32_t>(i);
      const float a = 0.05f * static_cast<float>(i) + static_cast<float>(c);
      const Vec3 spawn =
          scene->spawns[static_cast<std::size_t>(c - 1) % scene->spawns.size()].pose.p;
      in.head = Pose::translation(spawn + Vec3(0.2f * std::sin(a), 0, 0.2f * std::cos(a)));
      in.left_hand = Pose::translation(in.head.p + Vec3(-0.2f, -0.4f, -0.2f));
      in.right_hand = Pose::translation(in.head.p + Vec3(0.2f, -0.4f, -0.2f));
      // Acknowledged a few ticks late, as over a real link, so that deltas have history.
      in.ack_tick = latest > 3 ? latest - 3 : 0;
      NetEvent f;
      f.kind = NetEvent::Kind::Frame;
      f.conn = static_cast<ConnId>(c);
      f.bytes = channels[static_cast<std::size_t>(c)].payload(net::build_input(in));
      (*core)->handle(std::move(f), now);
    }
    (*core)->tick(now += dt);
    drain();
  }
  EXPECT_EQ(transport.closed, 0u);
  return read;
}

TEST(WorkerPool, ServerOutputIsTheSameForOneAndTwoThreads) {
  spdlog::set_level(spdlog::level::warn);
  constexpr int kClients = 24, kTicks = 90;
  Tokens auth;
  for (int c = 0; c < kClients; ++c) {
    auto token =
        net::mint_token(auth.key, "bot" + std::to_string(c), "127.0.0.1:7777", kWallClock, 3600);
    ASSERT_TRUE(token) << token.error().message;
    auth.tokens.push_back(*token);
  }
  std::size_t inline_snapshots = 0, one = 0, two = 0;
  const auto inline_read = run_server(0, auth, kTicks, inline_snapshots);
  const auto one_read = run_server(1, auth, kTicks, one);
  const auto two_read = run_server(2, auth, kTicks, two);
  // Every client got snapshots (most ticks), so the comparison is of real output.
  EXPECT_GT(inline_snapshots, static_cast<std::size_t>(kClients * kTicks / 2));
  EXPECT_EQ(one, inline_snapshots);
  EXPECT_EQ(two, inline_snapshots);
  for (int c = 1; c <= kClients; ++c) {
    const auto k = static_cast<std::size_t>(c);
    EXPECT_GT(inline_read[k].size(), 1000u) << "client " << c;
    EXPECT_EQ(one_read[k], inline_read[k]) << "client " << c << ": 1 thread";
    EXPECT_EQ(two_read[k], inline_read[k]) << "client " << c << ": 2 threads";
  }
}

}  // namespace
