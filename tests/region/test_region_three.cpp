// Three region servers over the large world (docs/regions/large-3.json: 3 x 3 rooms, 5000
// bodies, split into three columns along the inner walls), real processes over a real
// nats-server, with load: 12 vwbots (wandering near their spawns, grabbing and throwing bodies)
// on the centre server and three walkers (the C++ client library), one per server, walking
// through the doors between the west and centre columns and back, so their avatars cross and
// are redirected. Every second, the regions' owned models add up to the world's movable
// models; at the end no bot or walker was dropped (a Redirect followed is not a drop) and
// every walker crossed. Sized for CI on 2 cores: 12 bots and 3 walkers for 20 s (the issue's
// 60 bots for 60 s is a soak, not a CI test: each region server loads and steps the whole
// 5000-body world, three of them plus the bots fill two cores).
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <memory>
#include <thread>

#include <gtest/gtest.h>

#include "cli_runner.hpp"
#include "region/region_processes.hpp"
#include "vw/client/connection.hpp"
#include "vw/world/scenes.hpp"
#include "vw/world/world.hpp"

namespace {

using vw::client::Connection;

constexpr float kWalkSpeed = 1.4f;  // m/s
constexpr int kSeconds = 20;
constexpr int kBots = 12;

// From the spawn, 12.2 m (one room pitch) along +x and back, again and again: from a room of
// the west column (spawned in its east aisle) through the door into the centre column.
struct DoorWalk final : vw::client::PoseSource {
  explicit DoorWalk(const vw::Pose& spawn) : from(spawn) {}
  vw::client::AvatarPose sample(double t) override {
    const double leg = vw::scenes::kLargeRoomPitch / kWalkSpeed;
    const double phase = std::fmod(t, 2 * leg);
    const double along = phase < leg ? phase : 2 * leg - phase;  // ping-pong
    vw::Pose head = from;
    head.p.x += kWalkSpeed * static_cast<float>(along);
    return vw::client::spawn_avatar(head);
  }
  vw::Pose from;
};

// Everything the server has written so far (its pipe must not fill up either).
void drain_log(vwtest::ServerProcess& server) {
  for (std::size_t before = server.text.size() + 1; server.text.size() != before;) {
    before = server.text.size();
    server.read_some(0);
  }
}

TEST(RegionThree, ThreeRegionsOverTheLargeWorldOwnEveryBodyOnceUnderBotsAndCrossings) {
  vwtest::NatsServer nats;
  VW_REQUIRE_NATS(nats);
  vw::World world;
  ASSERT_TRUE(vw::scenes::build_large_world(world));
  const std::size_t movable = vwtest::movable_models(world);
  vwtest::RegionGroup three({"west", "centre", "east"});
  three.start(std::string(VW_DOCS_DIR) + "/regions/large-3.json", nats);
  ASSERT_EQ(three.owned_models(movable), static_cast<double>(movable));

  // The walkers: each server's first client gets the large world's first spawn point (room
  // r0_0's east aisle, in the west column), so the walkers on centre and east are redirected
  // to west at once, and every walker crosses into centre on its walk.
  vw::client::IoContext io;
  std::vector<std::unique_ptr<Connection>> walkers;
  for (int r = 0; r < 3; ++r) {
    vw::client::ClientOptions o;
    o.name = "walker-" + three.names[r];
    o.handshake_timeout_us = 30'000'000;  // a 5000-entry catalogue on a full machine
    walkers.push_back(std::make_unique<Connection>(
        io, vw::client::ServerAddress{"127.0.0.1", static_cast<std::uint16_t>(three.tcp[r])}, o));
    walkers.back()->set_on_tick([](Connection& c, std::int64_t) {
      if (!c.session().pose_source()) {
        c.session().set_pose_source(std::make_shared<DoorWalk>(c.session().spawn()));
      }
    });
    walkers.back()->start();
  }
  // Walkers first, so that each is its server's first client.
  const bool joined = [&] {
    // Bounded generously: each loads a 5000-entry catalogue, on a machine the servers fill.
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(60);
    while (std::chrono::steady_clock::now() < deadline) {
      io.run_for(std::chrono::milliseconds(20));
      bool all = true;
      for (auto& w : walkers) all = all && w->session().streaming();
      if (all) return true;
    }
    return false;
  }();
  ASSERT_TRUE(joined);
  vwtest::RunResult bots;
  const auto report = vwtest::region_temp_dir("vw-region-three-") / "bots.json";
  std::thread bot_thread([&] {
    bots = vwtest::run(VWBOTS_PATH, "--server 127.0.0.1:" + std::to_string(three.tcp[1]) +
                                        " --bots " + std::to_string(kBots) + " --duration " +
                                        std::to_string(kSeconds) + " --max-drops 0 --report " +
                                        report.string());
  });
  const auto t0 = std::chrono::steady_clock::now();
  int checked = 0;
  // Each walker's regions in the order it was served by them (from the server it is shown).
  std::vector<std::vector<std::string>> visited(walkers.size());
  auto note_regions = [&] {
    for (std::size_t i = 0; i < walkers.size(); ++i) {
      const int port = walkers[i]->server().port;
      for (std::size_t r = 0; r < three.tcp.size(); ++r) {
        if (three.tcp[r] == port && (visited[i].empty() || visited[i].back() != three.names[r])) {
          visited[i].push_back(three.names[r]);
          const double at =
              std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
          std::printf("%.2f s: %s is on %s (head at x %.2f)\n", at,
                      walkers[i]->session().options().name.c_str(), three.names[r].c_str(),
                      double(walkers[i]->session().avatar_pose().head.p.x));
        }
      }
    }
  };
  while (std::chrono::steady_clock::now() - t0 < std::chrono::seconds(kSeconds)) {
    io.run_for(std::chrono::milliseconds(20));
    note_regions();
    if (std::chrono::steady_clock::now() - t0 >= std::chrono::seconds(checked + 1)) {
      ++checked;
      for (auto& server : three.servers) drain_log(*server);
      EXPECT_EQ(three.owned_models(movable), static_cast<double>(movable)) << "second " << checked;
    }
  }
  // Every walker through the door into centre and back into west: its return leg crosses at
  // about 16 s of its walk, and a region switch waits for the 5000-entry catalogue, so allow a
  // little longer than the bots' run (bounded).
  auto crossed_both_ways = [&](const std::vector<std::string>& v) {
    const std::vector<std::string> door{"west", "centre"};
    const auto in = std::search(v.begin(), v.end(), door.begin(), door.end());
    return in != v.end() && std::find(in + 2, v.end(), "west") != v.end();
  };
  const auto extra = std::chrono::steady_clock::now() + std::chrono::seconds(20);
  while (!std::all_of(visited.begin(), visited.end(), crossed_both_ways) &&
         std::chrono::steady_clock::now() < extra) {
    io.run_for(std::chrono::milliseconds(20));
    note_regions();
  }
  std::uint64_t redirects = 0;
  for (std::size_t i = 0; i < walkers.size(); ++i) {
    std::string path;
    for (const auto& r : visited[i]) path += (path.empty() ? "" : " -> ") + r;
    EXPECT_TRUE(crossed_both_ways(visited[i]))
        << walkers[i]->session().options().name << " went " << path
        << " (never through the door west -> centre -> west)";
  }
  for (auto& w : walkers) {
    EXPECT_FALSE(w->session().closed()) << w->session().close_reason();
    EXPECT_EQ(w->redirect_failure(), "");
    std::printf("%s: %llu redirects followed, now on %s\n", w->session().options().name.c_str(),
                static_cast<unsigned long long>(w->redirects_followed()),
                w->server().str().c_str());
    redirects += w->redirects_followed();
  }
  // The walkers of centre and east are redirected to west at once (their spawn is there), and
  // each walker crosses the door twice.
  EXPECT_GE(redirects, 8u);
  for (auto& w : walkers) w->close("done");
  io.run_for(std::chrono::milliseconds(200));
  bot_thread.join();
  EXPECT_EQ(bots.status, 0) << bots.out << bots.err;
  // Failed crossings and refused handoff messages are logged by the servers (none expected;
  // printed, since a loaded machine may make a neighbour answer late).
  int failed_lines = 0;
  for (auto& server : three.servers) {
    drain_log(*server);
    for (const char* what : {"crossing failed", "handoff: refused"}) {
      for (std::size_t at = 0; (at = server->text.find(what, at)) != std::string::npos; ++at) {
        failed_lines += what[0] == 'c';
        std::printf("%s\n", server->text.substr(at, server->text.find('\n', at) - at).c_str());
      }
    }
  }
  // Refused peer messages change nothing (the ownership checks above hold): printed.
  const double refused = three.total("vw_region_handoff_refused_total");
  EXPECT_EQ(three.total("vw_region_crossings_refused_total"), 0.0);
  EXPECT_EQ(three.total("vw_region_bus_connected"), 3.0);
  std::printf(
      "three regions, %zu bodies, %d bots + 3 walkers for %d s: %d ownership checks, walker "
      "redirects %llu, body handoffs %.0f, avatars redirected %.0f, handoff messages refused "
      "%.0f, failed-crossing log lines %d\n",
      movable, kBots, kSeconds, checked, static_cast<unsigned long long>(redirects),
      three.total("vw_region_handoffs_in_total"), three.total("vw_region_avatars_redirected_total"),
      refused, failed_lines);
  std::filesystem::remove_all(report.parent_path());
}

}  // namespace
