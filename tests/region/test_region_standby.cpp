// vwserver --standby, end to end: west and east (real vwserver processes, each checkpointing to
// its own database beside the map) and a standby over a real nats-server. West is killed with
// SIGKILL (by its PID); the standby sees west's heartbeat lapse (3 s), claims west in the
// directory, restores west's bodies from west's database and serves it. Two clients (the C++
// client library) on west, given the directory (GET /directory of west and of east), find
// west's new server there and come back by themselves. Measured: the time from the kill to the
// standby serving and to the clients streaming from it; checked: every second after, the owned
// models of the standby and east add up to the world's movable models (none lost, none twice).
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <regex>
#include <thread>

#include <gtest/gtest.h>

#include "region/region_processes.hpp"
#include "vw/client/connection.hpp"
#include "vw/server/region/link.hpp"

namespace {

// A 12 m by 6 m floor with `models` (JSON objects, the crate mesh is "crate": 0.5 m boxes) in
// `dir`/NAME.json, split at x = 0 by `dir`/NAME-regions.json; that map's path.
std::string write_yard(const std::filesystem::path& dir, const std::string& name,
                       const std::string& models) {
  std::ofstream(dir / (name + ".json")) << R"({"version": 1, "name": ")" << name << R"(",
    "meshes": {"slab": {"primitive": "box", "half_extents": [6, 0.25, 3]},
               "crate": {"primitive": "box", "half_extents": [0.25, 0.25, 0.25]}},
    "models": [
      {"name": "floor", "mesh": "slab", "kind": "stationary", "pose": {"p": [0, -0.25, 0]}},)"
                                        << models << R"(],
    "spawns": [{"name": "west", "pose": {"p": [-3, 1.6, 0]}}]})";
  const std::string map = (dir / (name + "-regions.json")).string();
  std::ofstream(map) << R"({"world": ")" << name << R"(.json")" << vwtest::kSplitAtZero;
  return map;
}

TEST(RegionStandby, AKilledRegionIsTakenOverFromItsDatabaseWithEveryModelOwnedOnce) {
  vwtest::NatsServer nats;
  VW_REQUIRE_NATS(nats);
  const auto dir = vwtest::region_temp_dir("vw-region-standby-");
  const std::string map = write_yard(dir, "yard", R"(
      {"name": "crate_w1", "mesh": "crate", "kind": "dynamic", "pose": {"p": [-3, 0.25, 1]}},
      {"name": "crate_w2", "mesh": "crate", "kind": "dynamic", "pose": {"p": [-4, 0.25, -1]}},
      {"name": "crate_w3", "mesh": "crate", "kind": "dynamic", "pose": {"p": [-2, 0.25, 0]}},
      {"name": "crate_e1", "mesh": "crate", "kind": "dynamic", "pose": {"p": [3, 0.25, 1]}},
      {"name": "crate_e2", "mesh": "crate", "kind": "dynamic", "pose": {"p": [4, 0.25, -1]}})");
  constexpr double kMovable = 5;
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
  // The clients, on this thread's context: every wait below runs it.
  vw::client::IoContext io;
  std::vector<std::unique_ptr<vw::client::Connection>> clients;
  for (int i = 0; i < 2; ++i) {
    vw::client::ClientOptions o;
    o.name = "client-" + std::to_string(i);
    clients.push_back(std::make_unique<vw::client::Connection>(
        io, vw::client::ServerAddress{"127.0.0.1", static_cast<std::uint16_t>(two.tcp[0])}, o));
    clients.back()->set_directory(
        {{"127.0.0.1", static_cast<std::uint16_t>(two.http[0])},  // west's: dead after the kill
         {"127.0.0.1", static_cast<std::uint16_t>(two.http[1])}});
    clients.back()->start();
  }
  auto run_until = [&](auto&& done, std::chrono::milliseconds timeout) {
    const auto deadline = std::chrono::steady_clock::now() + timeout;
    while (!done() && std::chrono::steady_clock::now() < deadline) {
      io.run_for(std::chrono::milliseconds(20));
      standby.read_some(0);
    }
    return done();
  };
  auto all_on = [&](int port) {
    return std::all_of(clients.begin(), clients.end(), [&](auto& c) {
      return c->server().port == port && c->session().streaming() && !c->region_name().empty();
    });
  };
  ASSERT_TRUE(run_until([&] { return all_on(two.tcp[0]); }, std::chrono::seconds(20)));
  for (auto& c : clients) EXPECT_EQ(c->region_name(), "west");
  run_until([] { return false; }, std::chrono::milliseconds(1500));  // west checkpoints (0.5 s)
  const auto killed = std::chrono::steady_clock::now();
  two.servers[0]->kill9();
  ASSERT_TRUE(run_until(
      [&] { return standby.text.find("metrics and health on HTTP") != std::string::npos; },
      std::chrono::seconds(20)))
      << standby.text;
  const double serving =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - killed).count();
  // The clients lost west at the kill, and come back through the directory.
  EXPECT_TRUE(run_until([&] { return all_on(standby_tcp); }, std::chrono::seconds(15)));
  const double back =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - killed).count();
  for (auto& c : clients) {
    EXPECT_EQ(c->server().port, standby_tcp) << c->directory_failure();
    EXPECT_EQ(c->directory_reconnects(), 1u) << c->directory_failure();
    EXPECT_EQ(c->directory_failure(), "");
    EXPECT_TRUE(c->session().streaming()) << c->session().close_reason();
  }
  std::printf("clients streaming from the standby %.2f s after west was killed\n", back);
  EXPECT_NE(standby.text.find("standby: region west lapsed"), std::string::npos) << standby.text;
  EXPECT_TRUE(std::regex_search(
      standby.text,
      std::regex(
          R"(persistence: restored [1-9]\d* of \d+ saved models from '.*yard-regions\.west\.state\.db')")))
      << standby.text;
  std::printf("standby serving west %.2f s after west was killed (heartbeat lapse 3 s)\n", serving);
  for (int second = 0; second < 3; ++second) {
    run_until([] { return false; }, std::chrono::seconds(1));
    double owned = -1;
    for (int tries = 0; tries < 5 && owned != kMovable; ++tries) {
      if (tries > 0) std::this_thread::sleep_for(std::chrono::milliseconds(50));
      owned =
          vwtest::RegionGroup::total_over({standby_http, two.http[1]}, "vw_region_owned_models");
    }
    EXPECT_EQ(owned, kMovable) << "second " << second << "\n" << standby.text;
  }
  EXPECT_EQ(vwtest::sample(vwtest::metrics(standby_http), "vw_region_owned_models"), 3.0);
  // Clients find west's new server in the directory (GET /directory on any region server).
  const std::regex moved("\\{\"address\":\"127\\.0\\.0\\.1:" + std::to_string(standby_tcp) +
                         "\",\"age\":[^,]+,\"load\":[^,]+,\"name\":\"west\"");
  std::string listed;
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(5);
  while (!std::regex_search(listed, moved) && std::chrono::steady_clock::now() < deadline) {
    run_until([] { return false; }, std::chrono::milliseconds(100));
    listed = vwtest::http_get(two.http[1], "/directory");
  }
  EXPECT_TRUE(std::regex_search(listed, moved)) << listed;
  for (auto& c : clients) {
    EXPECT_TRUE(c->session().streaming()) << c->session().close_reason();
    c->close("done");
  }
  run_until([&] { return false; }, std::chrono::milliseconds(200));
  std::filesystem::remove_all(dir);
}

// Who owns each model, asked of the regions themselves over the bus (OwnersQuery, as a starting
// region asks): model index -> the regions that claim it.
std::map<std::uint32_t, std::vector<std::uint32_t>> claims(const std::string& map_file,
                                                           const vwtest::NatsServer& nats) {
  namespace region = vw::server::region;
  std::map<std::uint32_t, std::vector<std::uint32_t>> out;
  auto map = region::read_region_map(map_file);
  EXPECT_TRUE(map) << map.error().message;
  region::BusOptions bo;
  bo.url = nats.url();
  auto bus = region::Bus::connect(bo);
  EXPECT_TRUE(bus) << bus.error().message;
  if (!map || !bus) return out;
  const std::string reply = std::string(region::kOwnersReplyPrefix) + "test";
  EXPECT_TRUE((*bus)->subscribe(reply));
  std::vector<std::uint32_t> all;
  for (std::uint32_t r = 0; r < map->regions.size(); ++r) all.push_back(r);
  auto answers =
      region::owners_now(**bus, *map, static_cast<std::uint32_t>(all.size()), all, 5.0, reply);
  EXPECT_TRUE(answers) << answers.error().message;
  EXPECT_EQ(answers->size(), all.size()) << "a region did not answer";
  for (const auto& a : *answers) {
    for (std::uint32_t m : a.owned) out[m].push_back(a.from);
  }
  return out;
}

// West's database holds the world as it started (its checkpoints are a minute apart); at once a
// crate slides from west into east and another from east into west, and west is killed right
// after both handoffs. The standby restores west from that older state, which has the first
// crate in west and the second in east: without asking east it would own the first crate
// twice over (east owns it too) and the second not at all. It asks: every model has exactly
// one owner, by the regions' own answers.
TEST(RegionStandby, ATakeoverAfterHandoffsSinceTheCheckpointLeavesEveryModelOwnedOnce) {
  vwtest::NatsServer nats;
  VW_REQUIRE_NATS(nats);
  const auto dir = vwtest::region_temp_dir("vw-region-standby-handoff-");
  const std::string map = write_yard(dir, "slide", R"(
      {"name": "crate_w", "mesh": "crate", "kind": "dynamic", "pose": {"p": [-3, 0.25, 1]}},
      {"name": "slider_we", "mesh": "crate", "kind": "dynamic", "pose": {"p": [-0.3, 0.25, 1.5]},
       "velocity": [3, 0, 0]},
      {"name": "slider_ew", "mesh": "crate", "kind": "dynamic", "pose": {"p": [0.3, 0.25, -1.5]},
       "velocity": [-3, 0, 0]},
      {"name": "crate_e", "mesh": "crate", "kind": "dynamic", "pose": {"p": [3, 0.25, -1]}})");
  constexpr std::size_t kMovable = 4;
  vwtest::TwoRegions two;
  two.start(map, nats, {"--checkpoint-interval", "60"}, /*no_db=*/false);
  const int standby_http = vwtest::free_port(), standby_tcp = vwtest::free_port();
  vwtest::ServerProcess standby;
  ASSERT_TRUE(standby.start(
      {"--regions", map, "--nats", nats.url(), "--standby", "--region", "west", "--tcp-port",
       std::to_string(standby_tcp), "--udp-port", "0", "--http-port", std::to_string(standby_http)},
      true));
  ASSERT_TRUE(
      standby.wait_line(std::regex("standby: watching regions west"), std::chrono::seconds(20)))
      << standby.text;
  // Both sliders handed over (each region adopted one), then west dies at once.
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(10);
  while (vwtest::sample(vwtest::metrics(two.http[0]), "vw_region_handoffs_in_total") < 1 ||
         vwtest::sample(vwtest::metrics(two.http[1]), "vw_region_handoffs_in_total") < 1) {
    ASSERT_LT(std::chrono::steady_clock::now(), deadline) << "the sliders were not handed over";
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  two.servers[0]->kill9();
  ASSERT_TRUE(standby.wait_line(std::regex("metrics and health on HTTP"), std::chrono::seconds(20)))
      << standby.text;
  EXPECT_TRUE(std::regex_search(
      standby.text, std::regex(R"(owners reconciled with regions east: 1 models of this world )"
                               R"(are theirs now, 1 were handed here)")))
      << standby.text;
  for (int second = 0; second < 3; ++second) {
    std::this_thread::sleep_for(std::chrono::seconds(1));
    const auto owners = claims(map, nats);
    EXPECT_EQ(owners.size(), kMovable) << "second " << second << ": a model has no owner";
    for (const auto& [model, regions] : owners) {
      EXPECT_EQ(regions.size(), 1u)
          << "second " << second << ": model " << model << " has " << regions.size() << " owners";
    }
  }
  std::filesystem::remove_all(dir);
}

}  // namespace
