// Region servers as processes: two real vwserver binaries (VWSERVER_PATH) split the default
// world at x = 0 over a real nats-server. Every second, the regions' owned models (GET /metrics)
// add up to the world's movable models; a second server for a region already served is refused;
// a body moving far from the border is seen moving by the neighbour's clients.
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <regex>
#include <thread>

#include <gtest/gtest.h>

#include "region/region_processes.hpp"
#include "vw/client/connection.hpp"
#include "vw/world/scenes.hpp"
#include "vw/world/world.hpp"

namespace {

using vwtest::kSplitAtZero;
using vwtest::TwoRegions;

std::filesystem::path temp_dir() {
  return vwtest::region_temp_dir("vw-region-servers-");
}

TEST(RegionServers, TwoRegionsOwnEveryMovableModelOnceAndASecondOwnerIsRefused) {
  vwtest::NatsServer nats;
  VW_REQUIRE_NATS(nats);
  vw::World world;
  ASSERT_TRUE(vw::scenes::build_default_world(world));
  const std::size_t movable = vwtest::movable_models(world);
  const auto dir = temp_dir();
  const std::string map = (dir / "split.json").string();
  std::ofstream(map) << R"({"scene": "default")" << kSplitAtZero;
  TwoRegions two;
  two.start(map, nats);
  const double bytes_before = two.total("vw_region_bus_bytes_out_total");
  const auto rest = std::chrono::steady_clock::now();
  two.check_ownership(4, movable);
  // The models near x = 0 are ghosts on the other side.
  EXPECT_GT(two.total("vw_region_ghosts"), 0.0);
  // Printed: the bus bytes of a world at rest (border ghosts, heartbeats).
  std::printf("bus bytes out, both regions, default world at rest: %.0f B/s\n",
              (two.total("vw_region_bus_bytes_out_total") - bytes_before) /
                  std::chrono::duration<double>(std::chrono::steady_clock::now() - rest).count());
  vwtest::ServerProcess second;
  ASSERT_TRUE(second.start({"--regions", map, "--region", "west", "--nats", nats.url(),
                            "--tcp-port", "0", "--udp-port", "0", "--no-db"},
                           true));
  const auto t0 = std::chrono::steady_clock::now();
  EXPECT_EQ(second.wait_exit(std::chrono::seconds(20)), 1) << second.text;
  std::printf("refused server exited after %.2f s\n",
              std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
  EXPECT_NE(second.text.find("already served by west@"), std::string::npos) << second.text;
  std::filesystem::remove_all(dir);
}

// A ball rolling at 4 m/s between two walls crosses x = 0 again and again: each crossing is a
// handoff between the two processes, and the owned models still add up every second.
TEST(RegionServers, ABallRollingAcrossTheBorderIsHandedOverBetweenProcesses) {
  vwtest::NatsServer nats;
  VW_REQUIRE_NATS(nats);
  const auto dir = temp_dir();
  std::ofstream(dir / "lane.json") << R"({"version": 1, "name": "lane",
    "meshes": {"slab": {"primitive": "box", "half_extents": [6, 0.25, 2]},
               "wall": {"primitive": "box", "half_extents": [0.1, 1, 2]},
               "ball": {"primitive": "ico_sphere", "radius": 0.2, "subdivisions": 2},
               "crate": {"primitive": "box", "half_extents": [0.25, 0.25, 0.25]}},
    "models": [
      {"name": "floor", "mesh": "slab", "kind": "stationary", "pose": {"p": [0, -0.25, 0]}},
      {"name": "wall_w", "mesh": "wall", "kind": "stationary", "pose": {"p": [-5, 1, 0]}},
      {"name": "wall_e", "mesh": "wall", "kind": "stationary", "pose": {"p": [5, 1, 0]}},
      {"name": "ball", "mesh": "ball", "kind": "dynamic", "pose": {"p": [-3, 0.2, 0]},
       "velocity": [4, 0, 0], "material": {"restitution": 0.9, "friction": 0.05}},
      {"name": "crate_w", "mesh": "crate", "kind": "dynamic", "pose": {"p": [-2, 0.25, 1.5]}},
      {"name": "crate_e", "mesh": "crate", "kind": "dynamic", "pose": {"p": [2, 0.25, 1.5]}}]})";
  const std::string map = (dir / "lane-regions.json").string();
  std::ofstream(map) << R"({"world": "lane.json")" << kSplitAtZero;
  TwoRegions two;
  two.start(map, nats);
  two.check_ownership(4, 3);
  const double in = two.total("vw_region_handoffs_in_total");
  const double out = two.total("vw_region_handoffs_out_total");
  EXPECT_GE(in, 1.0) << two.servers[0]->text;
  EXPECT_GE(out, in - 2);  // a Done or two may still be on its way
  EXPECT_EQ(two.total("vw_region_handoffs_failed_total"), 0.0);
  std::printf("ball handoffs in 4 s: %.0f\n", in);
  std::filesystem::remove_all(dir);
}

// A ball rolling to and fro between two walls 4 m inside west (its margin is 1 m: never a border
// ghost), set going by the world file (velocity 4 m/s), as a client of east is shown it: it moves
// (west sends its state to east 4 times a second while it is awake, and east's step carries it
// on between), never standing still for 0.5 s while it rolls. Before, east showed it where the
// world file put it.
TEST(RegionServers, ABodyFarFromTheBorderIsSeenMovingOnTheNeighbour) {
  vwtest::NatsServer nats;
  VW_REQUIRE_NATS(nats);
  const auto dir = temp_dir();
  std::ofstream(dir / "far.json") << R"({"version": 1, "name": "far",
    "meshes": {"slab": {"primitive": "box", "half_extents": [6, 0.25, 4]},
               "wall": {"primitive": "box", "half_extents": [1.5, 1, 0.1]},
               "ball": {"primitive": "ico_sphere", "radius": 0.2, "subdivisions": 2},
               "crate": {"primitive": "box", "half_extents": [0.25, 0.25, 0.25]}},
    "models": [
      {"name": "floor", "mesh": "slab", "kind": "stationary", "pose": {"p": [0, -0.25, 0]}},
      {"name": "wall_s", "mesh": "wall", "kind": "stationary", "pose": {"p": [-4, 1, 3.5]}},
      {"name": "wall_n", "mesh": "wall", "kind": "stationary", "pose": {"p": [-4, 1, -3.5]}},
      {"name": "ball", "mesh": "ball", "kind": "dynamic", "pose": {"p": [-4, 0.2, -2]},
       "velocity": [0, 0, 4], "material": {"restitution": 0.9, "friction": 0.05}},
      {"name": "crate_e", "mesh": "crate", "kind": "dynamic", "pose": {"p": [3, 0.25, 2]}}],
    "spawns": [{"name": "east", "pose": {"ypr_deg": [90, 0, 0], "p": [3, 1.6, 0]}}]})";
  const std::string map = (dir / "far-regions.json").string();
  std::ofstream(map) << R"({"world": "far.json")" << kSplitAtZero;
  TwoRegions two;
  two.start(map, nats);
  vw::client::ClientOptions o;
  o.name = "watcher";
  auto c =
      vw::client::Connection::connect({"127.0.0.1", static_cast<std::uint16_t>(two.tcp[1])}, o);
  ASSERT_TRUE(c) << c.error().message;
  auto& s = (*c)->session();
  std::optional<std::uint64_t> ball;
  for (const auto& [id, m] : s.models()) {
    if (m.name == "ball") ball = id;
  }
  ASSERT_TRUE(ball);
  (*c)->poll(std::chrono::milliseconds(500));  // its first snapshots (before: the catalogue's pose)
  // Every 10 ms for 3 s: the ball as east shows it, and when it last changed.
  struct Change {
    double at;
    vw::Vec3 p;
  };
  std::vector<Change> changes;
  const auto t0 = std::chrono::steady_clock::now();
  for (double t = 0; t < 3.0;
       t = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count()) {
    (*c)->poll(std::chrono::milliseconds(10));
    for (const auto& mp : s.poses_at(vw::client::Connection::now_us())) {
      if (mp.model_id == *ball && (changes.empty() || changes.back().p != mp.pose.p)) {
        changes.push_back({t, mp.pose.p});
      }
    }
  }
  ASSERT_FALSE(s.closed()) << s.close_reason();
  ASSERT_GE(changes.size(), 2u) << "east showed the ball standing still for 3 s";
  double still = 0;  // the longest the ball was shown standing still between two changes
  float z_min = changes[0].p.z, z_max = z_min, x_far = -1e9f;
  for (std::size_t k = 1; k < changes.size(); ++k) {
    still = std::max(still, changes[k].at - changes[k - 1].at);
    z_min = std::min(z_min, changes[k].p.z);
    z_max = std::max(z_max, changes[k].p.z);
    x_far = std::max(x_far, changes[k].p.x);
  }
  std::printf(
      "east showed the far ball change %zu times in 3 s, z %.2f..%.2f, standing still at most "
      "%.0f ms; bus bytes out, both regions, %.0f B\n",
      changes.size(), double(z_min), double(z_max), still * 1e3,
      two.total("vw_region_bus_bytes_out_total"));
  EXPECT_GT(z_max - z_min, 1.0f) << "east showed the ball rolling less than 1 m";
  EXPECT_GT(changes.back().at - changes.front().at, 2.0) << "east stopped showing it move";
  EXPECT_LT(still, 0.5) << "east showed the rolling ball standing still for " << still << " s";
  EXPECT_LT(x_far, -1.0f) << "the ball came within the margin: this test is of far bodies";
  (*c)->close();
  std::filesystem::remove_all(dir);
}

}  // namespace
