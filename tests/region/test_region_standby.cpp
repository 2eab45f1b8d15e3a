// vwserver --standby, end to end: west and east (real vwserver processes, each checkpointing to
// its own database beside the map) and a standby over a real nats-server. West is killed with
// SIGKILL (by its PID); the standby sees west's heartbeat lapse (3 s), claims west in the
// directory, restores west's bodies from west's database and serves it. Measured: the time from
// the kill to the standby serving; checked: every second after, the owned models of the
// standby and east add up to the world's movable models (none lost, none twice).
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <regex>
#include <thread>

#include <gtest/gtest.h>

#include "region/region_processes.hpp"

namespace {

TEST(RegionStandby, AKilledRegionIsTakenOverFromItsDatabaseWithEveryModelOwnedOnce) {
  vwtest::NatsServer nats;
  VW_REQUIRE_NATS(nats);
  const auto dir = vwtest::region_temp_dir("vw-region-standby-");
  std::ofstream(dir / "yard.json") << R"({"version": 1, "name": "yard",
    "meshes": {"slab": {"primitive": "box", "half_extents": [6, 0.25, 3]},
               "crate": {"primitive": "box", "half_extents": [0.25, 0.25, 0.25]}},
    "models": [
      {"name": "floor", "mesh": "slab", "kind": "stationary", "pose": {"p": [0, -0.25, 0]}},
      {"name": "crate_w1", "mesh": "crate", "kind": "dynamic", "pose": {"p": [-3, 0.25, 1]}},
      {"name": "crate_w2", "mesh": "crate", "kind": "dynamic", "pose": {"p": [-4, 0.25, -1]}},
      {"name": "crate_w3", "mesh": "crate", "kind": "dynamic", "pose": {"p": [-2, 0.25, 0]}},
      {"name": "crate_e1", "mesh": "crate", "kind": "dynamic", "pose": {"p": [3, 0.25, 1]}},
      {"name": "crate_e2", "mesh": "crate", "kind": "dynamic", "pose": {"p": [4, 0.25, -1]}}]})";
  constexpr double kMovable = 5;
  const std::string map = (dir / "yard-regions.json").string();
  std::ofstream(map) << R"({"world": "yard.json")" << vwtest::kSplitAtZero;
  vwtest::TwoRegions two;
  two.start(map, nats, {"--checkpoint-interval", "0.5"}, /*no_db=*/false);
  const int standby_http = vwtest::free_port(), standby_tcp = vwtest::free_port();
  vwtest::ServerProcess standby;
  ASSERT_TRUE(standby.start({"--regions", map, "--nats", nats.url(), "--standby", "--tcp-port",
                             std::to_string(standby_tcp), "--udp-port", "0", "--http-port",
                             std::to_string(standby_http), "--checkpoint-interval", "0.5"},
                            true));
  ASSERT_TRUE(standby.wait_line(std::regex("standby: watching regions west, east"),
                                std::chrono::seconds(20)))
      << standby.text;
  EXPECT_EQ(two.total("vw_region_owned_models"), kMovable);
  std::this_thread::sleep_for(std::chrono::milliseconds(1500));  // west checkpoints (0.5 s)
  const auto killed = std::chrono::steady_clock::now();
  two.servers[0]->kill9();
  ASSERT_TRUE(standby.wait_line(std::regex("metrics and health on HTTP"), std::chrono::seconds(20)))
      << standby.text;
  const double serving =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - killed).count();
  EXPECT_NE(standby.text.find("standby: region west lapsed"), std::string::npos) << standby.text;
  EXPECT_TRUE(std::regex_search(
      standby.text,
      std::regex(
          R"(persistence: restored [1-9]\d* of \d+ saved models from '.*yard-regions\.west\.state\.db')")))
      << standby.text;
  std::printf("standby serving west %.2f s after west was killed (heartbeat lapse 3 s)\n", serving);
  for (int second = 0; second < 3; ++second) {
    std::this_thread::sleep_for(std::chrono::seconds(1));
    double owned = -1;
    for (int tries = 0; tries < 5 && owned != kMovable; ++tries) {
      if (tries > 0) std::this_thread::sleep_for(std::chrono::milliseconds(50));
      owned =
          vwtest::RegionGroup::total_over({standby_http, two.http[1]}, "vw_region_owned_models");
    }
    EXPECT_EQ(owned, kMovable) << "second " << second << "\n" << standby.text;
  }
  EXPECT_EQ(vwtest::sample(vwtest::metrics(standby_http), "vw_region_owned_models"), 3.0);
  std::filesystem::remove_all(dir);
}

}  // namespace
