// Region servers as processes: two real vwserver binaries (VWSERVER_PATH) split the default
// world at x = 0 over a real nats-server. Every second, the regions' owned models (GET /metrics)
// add up to the world's movable models; a second server for a region already served is refused.
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <regex>
#include <thread>

#include <gtest/gtest.h>

#include "region/region_processes.hpp"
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

}  // namespace
