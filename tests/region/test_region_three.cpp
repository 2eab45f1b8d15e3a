// Three region servers over the large world (docs/regions/large-3.json: 3 x 3 rooms, 5000
// bodies, split into three columns along the inner walls), real processes over a real
// nats-server, with load: 12 vwbots (wandering near their spawns, grabbing and throwing bodies)
// on the centre server, three walkers (the C++ client library), one per server, walking
// through the doors between the west and centre columns and back, so their avatars cross and
// are redirected, and two throwers (region_thrower.hpp) throwing bodies through that door on
// purpose, one each way. Every second, the regions' owned models add up to the world's movable
// models; at the end no bot or walker was dropped (a Redirect followed is not a drop), every
// walker crossed, bodies were handed over the border both ways, each thrown body's poses are
// continuous through the door and none was below the floor. Sized for CI on 2 cores: 12 bots and 3
// walkers for 20 s (the 60 bots for 60 s is a soak, not a CI test: each region server loads
// and steps the whole 5000-body world, three of them plus the bots fill two cores).
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <memory>
#include <thread>
#include <utility>

#include <gtest/gtest.h>

#include "cli_runner.hpp"
#include "region/region_processes.hpp"
#include "region/region_thrower.hpp"
#include "vw/client/connection.hpp"
#include "vw/world/scenes.hpp"
#include "vw/world/world.hpp"

namespace {

using vw::client::Connection;

constexpr float kWalkSpeed = 1.4f;  // m/s
constexpr int kSeconds = 20;
constexpr int kBots = 12;
constexpr int kThrows = 3;  // per thrower

// The thrown bodies: each thrower threw, bodies crossed the border both ways, and every pose
// shown of a thrown body within 0.75 m of the border (its flight through the door: the throw
// is from 1.25 m before it, the handoff when its centre crosses) follows the one before
// within what it can move in the ticks between, or the wall time between if longer (a thrown body
// flies at 5 m/s; 12 m/s bounds it with its fall) plus 0.15 m, and no body is ever shown below the
// floor. (Before the old owner simulated an offered body until its Release, the new owner's clients
// saw it step back 0.33-0.47 m in one tick as it adopted the offered state: one run in four failed
// here.) Seen by both throwers: the owner streams it to its clients, the neighbour its ghost, then
// the other way round.
void check_throws(const std::vector<std::unique_ptr<vwtest::Thrower>>& throwers, float border) {
  constexpr float kMaxSpeed = 12.0f, kSlack = 0.15f, kNear = 0.75f, kFloor = 0.05f;
  int crossed_east = 0, crossed_west = 0;
  std::size_t pairs = 0, across = 0;  // steps checked, and those from one side to the other
  float worst = 0, largest = 0;       // the largest step as a fraction of its bound, and in m
  std::size_t reverted = 0;           // poses shown that were an older one again (see below)
  std::size_t reverted_own = 0;       // of those, by the server simulating it, over 1 mm
  std::size_t reverted_ghost = 0;     // by the other server (its ghost of the body)
  for (std::size_t i = 0; i < throwers.size(); ++i) {
    const auto& t = *throwers[i];
    const bool west = !t.thrown().empty() && t.thrown()[0].from.x < border;  // its server's side
    EXPECT_GT(t.thrown().size(), 0u)
        << "thrower " << i << " threw nothing (of " << t.candidates() << " bodies by its door, "
        << t.grabs_refused() << " grabs refused)";
    for (const auto& b : t.thrown()) {
      // Where the other thrower's server last showed it (it flew towards that one).
      const auto& other = throwers[1 - i]->shown();
      const auto it = other.find(b.name);
      if (it == other.end() || it->second.empty()) continue;
      const float x = it->second.back().p.x;
      const auto own = t.shown().find(b.name);
      std::printf(
          "%s: from x %.2f, last shown at x %.2f by the other side, %.2f by its own\n",
          b.name.c_str(), double(b.from.x), double(x),
          own != t.shown().end() && !own->second.empty() ? double(own->second.back().p.x) : 0.0);
      crossed_east += b.from.x < border && x > border;
      crossed_west += b.from.x > border && x < border;
    }
    for (const auto& [name, shown] : t.shown()) {
      const vwtest::Thrower::Shown* fresh = nullptr;
      for (std::size_t k = 0; k < shown.size(); ++k) {
        const auto& c = shown[k];
        EXPECT_GT(c.p.y, kFloor) << name << " below the floor, tick " << c.tick;
        if (fresh && c.port != fresh->port) fresh = nullptr;  // another server's ticks
        // A return to exactly a pose shown before. Shown by the server that simulates the body
        // (its side of the border), checked as any other step: a deferred entity's older
        // baseline value did it before snapshot values were kept as of the tick that set them
        // (docs/PROTOCOL.md section 7); what is left is a body at rest that bots push about
        // going back to a quantised pose it had (0-1 a run over 1 mm). The neighbour's ghost of
        // a body does it often (tens a run, with or without as-of snapshots: a region matter,
        // not the snapshots'): counted and stepped over (compared with the pose before it).
        if (fresh && c.p != fresh->p &&
            std::any_of(shown.begin() + static_cast<std::ptrdiff_t>(k > 64 ? k - 64 : 0),
                        shown.begin() + static_cast<std::ptrdiff_t>(k),
                        [&](const auto& e) { return e.port == c.port && e.p == c.p; })) {
          ++reverted;
          if (std::abs(c.p.x - border) > kNear && (c.p.x < border) != west) {
            ++reverted_ghost;
            continue;
          }
          if (std::abs(c.p.x - border) > kNear && glm::length(c.p - fresh->p) > 1e-3f) {
            ++reverted_own;
          }
        }
        const auto* a = std::exchange(fresh, &c);
        if (!a || std::abs(a->p.x - border) > kNear || std::abs(c.p.x - border) > kNear) continue;
        // What it can move in the ticks between, or in the wall time between, whichever is
        // longer: a server under time dilation (or behind after a late tick) takes longer than
        // 1/60 s a tick, while its neighbour's ghosts move the body at the neighbour's pace.
        const float ticks = static_cast<float>(c.tick - a->tick) / 60.0f;
        const float wall = static_cast<float>(c.at_us - a->at_us) * 1e-6f;
        const float bound = kMaxSpeed * std::max(ticks, wall) + kSlack;
        const float step = glm::length(c.p - a->p);
        ++pairs;
        across += (a->p.x < border) != (c.p.x < border);
        worst = std::max(worst, step / bound);
        if (c.tick - a->tick == 1) largest = std::max(largest, step);
        EXPECT_LE(step, bound) << name << " jumped " << step << " m from (" << a->p.x << ", "
                               << a->p.y << ", " << a->p.z << ") at tick " << a->tick << " to ("
                               << c.p.x << ", " << c.p.y << ", " << c.p.z << ") at tick " << c.tick
                               << ", " << wall * 1e3f << " ms later (thrower " << i << "'s view)";
      }
    }
  }
  EXPECT_GT(crossed_east, 0) << "no body thrown west -> centre ended in centre";
  EXPECT_GT(crossed_west, 0) << "no body thrown centre -> west ended in west";
  EXPECT_GT(across, 0u) << "no thrown body was seen crossing the border";
  EXPECT_LE(reverted_own, 4u) << "thrown bodies shown returning to an older pose by their owner";
  std::printf(
      "thrown: %zu east, %zu west; crossed east %d, west %d; %zu pose steps near the border "
      "checked (%zu across it), the largest %.2f of its bound, the largest in one tick %.3f m, "
      "%zu returns to an older pose (%zu by the owner over 1 mm, %zu by the neighbour's ghost); "
      "grabs refused %llu + %llu, "
      "corrections %llu + %llu\n",
      throwers[0]->thrown().size(), throwers[1]->thrown().size(), crossed_east, crossed_west, pairs,
      across, double(worst), double(largest), reverted, reverted_own, reverted_ghost,
      static_cast<unsigned long long>(throwers[0]->grabs_refused()),
      static_cast<unsigned long long>(throwers[1]->grabs_refused()),
      static_cast<unsigned long long>(throwers[0]->corrections()),
      static_cast<unsigned long long>(throwers[1]->corrections()));
}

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
  three.start(std::string(VW_DOCS_DIR) + "/regions/large-3.json", nats,
              {"--bandwidth-kbps", "8000"});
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
  // Walkers first, so that each is its server's first client (spawned in r0_0's east aisle).
  auto wait_for = [&](auto&& pred) {
    // Bounded generously: each loads a 5000-entry catalogue, on a machine the servers fill.
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(60);
    while (std::chrono::steady_clock::now() < deadline) {
      io.run_for(std::chrono::milliseconds(20));
      if (pred()) return true;
    }
    return false;
  };
  ASSERT_TRUE(wait_for([&] {
    return std::all_of(walkers.begin(), walkers.end(), [](auto& w) {
      return w->session().state() >= vw::client::SessionState::Loading;  // spawned
    });
  }));
  // The throwers, each its server's second client (spawned in r0_0's north aisle, in west):
  // one on west throws bodies east through the door from r0_0 into centre's r1_0, the other,
  // on east (redirected to west at once), walks through that door into r1_0 (a crossing) and
  // throws bodies west through it. Each watches every thrown body as its server shows it.
  const vw::Vec3 border_door{-vw::scenes::kLargeRoomPitch / 2, 1.6f, -vw::scenes::kLargeRoomPitch};
  const vw::scenes::LargeWorldDef def{};
  std::vector<std::unique_ptr<vwtest::Thrower>> throwers;
  throwers.push_back(std::make_unique<vwtest::Thrower>(
      world, vw::scenes::large_room_centre(def, 0, 0), 1.0f, three.tcp[0], kThrows));
  throwers.push_back(std::make_unique<vwtest::Thrower>(
      world, vw::scenes::large_room_centre(def, 1, 0), -1.0f, three.tcp[1], kThrows,
      std::vector<vw::Vec3>{border_door - vw::Vec3(2, 0, 0), border_door + vw::Vec3(1.1f, 0, 0),
                            border_door + vw::Vec3(1.8f, 0, 0.6f)}));
  std::vector<std::string> thrown_names;
  vwtest::ThrowTurns turns{.throwers = throwers.size()};
  std::vector<std::unique_ptr<Connection>> thrower_connections;
  for (std::size_t i = 0; i < throwers.size(); ++i) {
    vw::client::ClientOptions o;
    o.name = i == 0 ? "thrower-east" : "thrower-west";
    o.handshake_timeout_us = 30'000'000;
    const int port = three.tcp[i == 0 ? 0 : 2];
    thrower_connections.push_back(std::make_unique<Connection>(
        io, vw::client::ServerAddress{"127.0.0.1", static_cast<std::uint16_t>(port)}, o));
    vwtest::Thrower* t = throwers[i].get();
    t->watch(&thrown_names);
    t->take_turns(&turns, i);
    thrower_connections.back()->set_on_tick(
        [t](Connection& c, std::int64_t now) { t->tick(c, now); });
    thrower_connections.back()->start();
  }
  auto note_thrown = [&] {
    for (auto& t : throwers) {
      for (const auto& b : t->thrown()) {
        if (std::find(thrown_names.begin(), thrown_names.end(), b.name) == thrown_names.end()) {
          thrown_names.push_back(b.name);
        }
      }
    }
  };
  ASSERT_TRUE(wait_for([&] {
    return std::all_of(walkers.begin(), walkers.end(),
                       [](auto& w) { return w->session().streaming(); }) &&
           std::all_of(thrower_connections.begin(), thrower_connections.end(),
                       [](auto& c) { return c->session().streaming(); });
  }));
  vwtest::RunResult bots;
  const auto report = vwtest::region_temp_dir("vw-region-three-") / "bots.json";
  std::thread bot_thread([&] {
    bots = vwtest::run(VWBOTS_PATH, "--server 127.0.0.1:" + std::to_string(three.tcp[1]) +
                                        " --bots " + std::to_string(kBots) + " --duration " +
                                        std::to_string(kSeconds) + " --max-drops 0 --report " +
                                        report.string());
  });
  const auto t0 = std::chrono::steady_clock::now();
  const double bus_bytes_before = three.total("vw_region_bus_bytes_out_total");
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
    note_thrown();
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
  while ((!std::all_of(visited.begin(), visited.end(), crossed_both_ways) ||
          !std::all_of(throwers.begin(), throwers.end(), [](auto& t) { return t->done(); })) &&
         std::chrono::steady_clock::now() < extra) {
    io.run_for(std::chrono::milliseconds(20));
    note_regions();
    note_thrown();
  }
  // A second for the last throw to land, ownership still exact.
  for (const auto until = std::chrono::steady_clock::now() + std::chrono::seconds(1);
       std::chrono::steady_clock::now() < until;) {
    io.run_for(std::chrono::milliseconds(20));
  }
  EXPECT_EQ(three.owned_models(movable), static_cast<double>(movable)) << "after the throws";
  check_throws(throwers, border_door.x);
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
  for (auto& c : thrower_connections) c->close("done");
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
  // Bodies handed over the west | centre border both ways (the throws; bots may add more).
  for (const int r : {0, 1}) {
    for (const char* name : {"vw_region_handoffs_in_total", "vw_region_handoffs_out_total"}) {
      EXPECT_GT(vwtest::sample(vwtest::metrics(three.http[r]), name), 0.0)
          << three.names[r] << " " << name;
    }
  }
  EXPECT_EQ(three.total("vw_region_crossings_refused_total"), 0.0);
  EXPECT_EQ(three.total("vw_region_bus_connected"), 3.0);
  const double run_seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  std::printf(
      "three regions, %zu bodies, %d bots + 3 walkers for %d s: %d ownership checks, walker "
      "redirects %llu, body handoffs %.0f, avatars redirected %.0f, handoff messages refused "
      "%.0f, failed-crossing log lines %d; bus bytes out, the three regions, %.0f B/s\n",
      movable, kBots, kSeconds, checked, static_cast<unsigned long long>(redirects),
      three.total("vw_region_handoffs_in_total"), three.total("vw_region_avatars_redirected_total"),
      refused, failed_lines,
      (three.total("vw_region_bus_bytes_out_total") - bus_bytes_before) / run_seconds);
  std::filesystem::remove_all(report.parent_path());
}

}  // namespace
