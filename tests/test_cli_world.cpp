// vwsim run and vwsim query, as a user (or a script) calls them.
#include <unistd.h>
#include <bit>
#include <cinttypes>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <sstream>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "cli_runner.hpp"
#include "vw/world/scenes.hpp"
#include "vw/world/world.hpp"

using vwtest::run;

namespace {

const std::string kVwsim = VWSIM_PATH;
const std::string kWorlds = std::string(VW_TEST_DATA) + "/worlds/";

std::vector<nlohmann::json> lines(const std::string& out) {
  std::vector<nlohmann::json> out_lines;
  std::istringstream in(out);
  for (std::string line; std::getline(in, line);) out_lines.push_back(nlohmann::json::parse(line));
  return out_lines;
}

nlohmann::json query(const std::string& args) {
  const auto r = run(kVwsim, "query " + args);
  EXPECT_EQ(r.status, 0) << args << ": " << r.err;
  if (r.status != 0) return {};
  EXPECT_EQ(r.out.find("null"), std::string::npos) << r.out;
  return r.json();
}

void expect_vec(const nlohmann::json& j, double x, double y, double z, double tol) {
  ASSERT_TRUE(j.is_array() && j.size() == 3) << j.dump();
  EXPECT_NEAR(j[0].get<double>(), x, tol) << j.dump();
  EXPECT_NEAR(j[1].get<double>(), y, tol) << j.dump();
  EXPECT_NEAR(j[2].get<double>(), z, tol) << j.dump();
}

void expect_bad(const std::string& args, const std::string& word) {
  const auto r = run(kVwsim, args);
  EXPECT_NE(r.status, 0) << args;
  EXPECT_NE(r.err.find(word), std::string::npos) << args << " -> stderr: " << r.err;
  EXPECT_EQ(r.out.find("nan"), std::string::npos) << r.out;
  EXPECT_EQ(r.out.find("null"), std::string::npos) << r.out;
}

}  // namespace

TEST(CliRun, JsonPrintsOneLinePerTickWithEveryMovable) {
  const auto r = run(kVwsim, "run --ticks 3 --json");
  ASSERT_EQ(r.status, 0) << r.err;
  const auto ticks = lines(r.out);
  ASSERT_EQ(ticks.size(), 3u) << r.out.substr(0, 400);
  for (std::size_t t = 0; t < ticks.size(); ++t) {
    const auto& j = ticks[t];
    EXPECT_EQ(j["tick"].get<int>(), static_cast<int>(t + 1));
    ASSERT_TRUE(j["bodies"].is_array());
    EXPECT_GE(j["bodies"].size(), 50u);
    for (const auto& b : j["bodies"]) {
      ASSERT_TRUE(b.contains("id") && b.contains("name") && b.contains("q") && b.contains("p"))
          << b.dump();
      EXPECT_TRUE(b["id"].is_number_unsigned());
      EXPECT_EQ(b["q"].size(), 4u);
      EXPECT_EQ(b["p"].size(), 3u);
    }
  }
  EXPECT_EQ(r.out.find("\"floor\""), std::string::npos) << "stationary models are not listed";
}

TEST(CliRun, WorldFileAndRate) {
  const auto r = run(kVwsim, "run --world " + kWorlds + "room.json --ticks 2 --rate 120 --json");
  ASSERT_EQ(r.status, 0) << r.err;
  const auto ticks = lines(r.out);
  ASSERT_EQ(ticks.size(), 2u);
  EXPECT_EQ(ticks[1]["bodies"].size(), 8u) << "7 dynamic + 1 kinematic";
}

TEST(CliRun, SummaryIsDeterministic) {
  const auto a = run(kVwsim, "run --ticks 30");
  const auto b = run(kVwsim, "run --ticks 30");
  ASSERT_EQ(a.status, 0) << a.err;
  for (const char* word : {"models", "ticks: 30", "step: mean", "asleep:", "state hash: 0x"}) {
    EXPECT_NE(a.out.find(word), std::string::npos) << word << " in:\n" << a.out;
  }
  const auto hash = [](const std::string& out) { return out.substr(out.find("state hash")); };
  EXPECT_EQ(hash(a.out), hash(b.out));
}

TEST(CliRun, BuiltInScenes) {
  const auto r = run(kVwsim, "run --scene pusher_grid --ticks 1 --json");
  ASSERT_EQ(r.status, 0) << r.err;
  EXPECT_EQ(lines(r.out)[0]["bodies"].size(), 901u);
  const auto pile = run(kVwsim, "run --scene pile --bodies 20 --ticks 1 --json");
  ASSERT_EQ(pile.status, 0) << pile.err;
  EXPECT_EQ(lines(pile.out)[0]["bodies"].size(), 20u);
}

TEST(CliRun, BadArguments) {
  expect_bad("run --ticks 3 --rate 10", "--rate");
  expect_bad("run --ticks 3 --rate 500", "--rate");
  expect_bad("run --ticks -1", "--ticks");
  expect_bad("run", "--ticks");
  expect_bad("run --ticks 1 --world " + kWorlds + "no_such_world.json", "no_such_world.json");
  expect_bad("run --ticks 1 --world " + kWorlds + "broken/bad_quat_count.json", "crate_2");
  expect_bad("run --ticks 1 --scene moon", "--scene");
  expect_bad("run --ticks 1 --world " + kWorlds + "room.json --scene pile", "--scene");
}

// Every float of --json reads back to the bits World::info holds (%.9g), and the per-tick hash
// is World::state_hash: an in-process world stepped alike must match bit for bit.
TEST(CliRun, JsonNumbersRoundTripBitForBit) {
  constexpr int kTicks = 20;
  const auto r = run(kVwsim, "run --ticks " + std::to_string(kTicks) + " --json");
  ASSERT_EQ(r.status, 0) << r.err;
  const auto ticks = lines(r.out);
  ASSERT_EQ(ticks.size(), static_cast<std::size_t>(kTicks));

  vw::World world;
  ASSERT_TRUE(vw::scenes::build_default_world(world).has_value());
  auto same = [](const nlohmann::json& printed, float held, const std::string& what) {
    const auto back = static_cast<float>(printed.get<double>());
    EXPECT_EQ(std::bit_cast<std::uint32_t>(back), std::bit_cast<std::uint32_t>(held))
        << what << ": printed " << printed.dump() << ", World::info holds " << held;
  };
  std::size_t checked = 0;
  bool some_moved = false;
  for (int t = 0; t < kTicks; ++t) {
    world.step(1.0f / 60.0f);
    const auto& j = ticks[static_cast<std::size_t>(t)];
    char hash[24];
    std::snprintf(hash, sizeof hash, "0x%016" PRIx64, world.state_hash());
    EXPECT_EQ(j["hash"], hash) << "tick " << t + 1;
    for (const char* phase : {"kinematic", "commit", "broadphase", "narrowphase", "solve",
                              "integrate", "continuous", "sleep", "total"}) {
      ASSERT_TRUE(j["step_ms"].contains(phase)) << phase << " in " << j["step_ms"].dump();
      EXPECT_GE(j["step_ms"][phase].get<double>(), 0.0) << phase;
    }
    for (const auto& b : j["bodies"]) {
      const auto id = vw::ModelId::unpack(b["id"].get<std::uint64_t>());
      const auto info = world.info(id);
      ASSERT_TRUE(info.has_value()) << b.dump();
      const std::string what = "tick " + std::to_string(t + 1) + " " + std::string(info->name);
      EXPECT_EQ(b["name"], std::string(info->name));
      EXPECT_EQ(b["kind"], vw::to_string(info->kind));
      EXPECT_EQ(b["asleep"].get<bool>(), info->sleeping) << what;
      const float q[4] = {info->pose.q.a, info->pose.q.b, info->pose.q.c, info->pose.q.d};
      for (int i = 0; i < 4; ++i) same(b["q"][i], q[i], what + " q");
      for (int i = 0; i < 3; ++i) {
        same(b["p"][i], info->pose.p[i], what + " p");
        same(b["v"][i], info->linear_velocity[i], what + " v");
        same(b["w"][i], info->angular_velocity[i], what + " w");
      }
      some_moved |= info->linear_velocity != vw::Vec3(0.0f);
      ++checked;
    }
  }
  EXPECT_GE(checked, 50u * kTicks);
  EXPECT_TRUE(some_moved) << "the check saw only zeros";
}

// --trace writes the --json records (step times apart) as they are made, one line per tick,
// while stdout keeps the summary.
TEST(CliRun, TraceFileHasOneRecordPerTick) {
  const std::string path = (std::filesystem::temp_directory_path() /
                            ("vwsim-trace-" + std::to_string(getpid()) + ".jsonl"))
                               .string();
  const std::string room = "--world " + kWorlds + "room.json --ticks 37 ";
  const auto traced = run(kVwsim, "run " + room + "--trace " + path);
  ASSERT_EQ(traced.status, 0) << traced.err;
  EXPECT_NE(traced.out.find("state hash: 0x"), std::string::npos) << traced.out;
  const auto records = lines(vwtest::read_file(path));
  std::filesystem::remove(path);
  const auto printed = run(kVwsim, "run " + room + "--json");
  ASSERT_EQ(printed.status, 0) << printed.err;
  const auto expected = lines(printed.out);
  ASSERT_EQ(records.size(), 37u);
  ASSERT_EQ(expected.size(), 37u);
  for (std::size_t t = 0; t < records.size(); ++t) {
    auto a = records[t], b = expected[t];
    EXPECT_EQ(a["tick"].get<int>(), static_cast<int>(t + 1));
    EXPECT_TRUE(a["step_ms"].is_object());
    a.erase("step_ms");
    b.erase("step_ms");
    EXPECT_EQ(a, b) << "tick " << t + 1;
  }
  EXPECT_EQ(records.back()["hash"].get<std::string>(),
            traced.out.substr(traced.out.find("state hash: ") + 12, 18));
}

TEST(CliRun, ThreadsDoNotChangeTheResult) {
  const auto one = run(kVwsim, "run --ticks 60 --threads 1");
  const auto two = run(kVwsim, "run --ticks 60 --threads 2");
  ASSERT_EQ(one.status, 0) << one.err;
  ASSERT_EQ(two.status, 0) << two.err;
  const auto hash = [](const std::string& out) { return out.substr(out.find("state hash")); };
  EXPECT_EQ(hash(one.out), hash(two.out));
}

TEST(CliRun, BadThreadsAndTrace) {
  expect_bad("run --ticks 1 --threads 0", "--threads");
  expect_bad("run --ticks 1 --threads -2", "--threads");
  expect_bad("run --ticks 1 --threads 100000", "--threads");
  expect_bad("run --ticks 1 --threads two", "--threads");
  expect_bad("run --ticks 1 --trace /no/such/dir/trace.jsonl", "/no/such/dir/trace.jsonl");
  expect_bad("run --ticks 1 --trace ''", "--trace");
}

TEST(CliQuery, RayStraightDownHitsTheFloorTop) {
  const auto j = query("ray --from 0,5,0 --dir 0,-2,0");
  ASSERT_TRUE(j["hit"].get<bool>()) << j.dump();
  EXPECT_EQ(j["model"], "floor");
  EXPECT_TRUE(j["id"].is_number_unsigned());
  EXPECT_TRUE(j["triangle"].is_number_unsigned());
  expect_vec(j["point"], 0, 0, 0, 1e-5);
  expect_vec(j["normal"], 0, 1, 0, 1e-5);
  EXPECT_NEAR(j["distance"].get<double>(), 5.0, 1e-5);
  // Through the floor there is nothing; with --max short of it there is nothing either.
  EXPECT_FALSE(query("ray --from 0,5,0 --dir 0,-1,0 --ignore floor")["hit"].get<bool>());
  EXPECT_FALSE(query("ray --from 0,5,0 --dir 0,-1,0 --max 4")["hit"].get<bool>());
  EXPECT_EQ(query("ray --from 0,1.5,0 --dir 0,0,-1")["model"], "wall_north");
}

TEST(CliQuery, LineOfSightAndVisibility) {
  EXPECT_TRUE(query("los --from 0,2.5,0 --to 3,2.5,3")["visible"].get<bool>());
  EXPECT_FALSE(query("los --from 0,1.5,0 --to 0,1.5,-7")["visible"].get<bool>());
  EXPECT_TRUE(query("los --from 0,1.5,0 --to 0,1.5,-7 --ignore wall_north")["visible"].get<bool>());
  const auto v = query("visibility --eye 0,2.5,0 --targets '3,2.5,3;0,1.5,-7;-3,2.5,3'");
  EXPECT_EQ(v["visible"], nlohmann::json::array({true, false, true})) << v.dump();
}

TEST(CliQuery, ClosestInsideOverlap) {
  const auto c = query("closest --point 0,0.5,0 --radius 1");
  ASSERT_TRUE(c["found"].get<bool>()) << c.dump();
  EXPECT_EQ(c["model"], "floor");
  expect_vec(c["point"], 0, 0, 0, 1e-5);
  EXPECT_NEAR(c["distance"].get<double>(), 0.5, 1e-5);
  EXPECT_FALSE(query("closest --point 0,2.5,0 --radius 0.1")["found"].get<bool>());

  const std::string room = "--world " + kWorlds + "room.json ";
  EXPECT_TRUE(query(room + "inside --model crate_1 --point 1,0.25,0")["inside"].get<bool>());
  EXPECT_FALSE(query(room + "inside --model crate_1 --point 1,2,0")["inside"].get<bool>());
  EXPECT_TRUE(query(room + "overlap --a door --b wall_north")["overlap"].get<bool>());
  EXPECT_FALSE(query(room + "overlap --a crate_1 --b ball")["overlap"].get<bool>());
  // --world may also follow the query kind.
  EXPECT_EQ(query("ray --from 1,3,0 --dir 0,-1,0 " + room)["model"], "crate_2");
}

// Needs step(): the ball of room.json falls from 1 m and rests on the floor.
TEST(CliQuery, TicksStepTheWorldFirst) {
  const std::string room = "--world " + kWorlds + "room.json ";
  const auto before = query(room + "ray --from -1,3,0.5 --dir 0,-1,0");
  EXPECT_EQ(before["model"], "ball");
  EXPECT_NEAR(before["point"][1].get<double>(), 1.15, 1e-2);
  const auto after = query(room + "--ticks 120 ray --from -1,3,0.5 --dir 0,-1,0");
  ASSERT_TRUE(after["hit"].get<bool>());
  EXPECT_LT(after["point"][1].get<double>(), 1.0) << after.dump();
}

TEST(CliQuery, BadArguments) {
  expect_bad("query ray --from 1,2 --dir 0,-1,0", "--from");
  expect_bad("query ray --from 0,1,0", "--dir");
  expect_bad("query ray --from 0,1,0 --dir 0,0,0", "--dir");
  expect_bad("query ray --from 0,1,0 --dir 0,-1,0 --max -3", "--max");
  expect_bad("query ray --from 0,1,0 --dir 0,-1,0 --ignore ghost", "--ignore");
  expect_bad("query los --from 0,1,0 --to nan,0,0", "--to");
  expect_bad("query visibility --eye 0,1,0 --targets '1,2,3;4,5'", "--targets");
  expect_bad("query visibility --eye 0,1,0", "--targets");
  expect_bad("query closest --point 0,1,0 --radius -1", "--radius");
  expect_bad("query inside --model nobody --point 0,0,0", "--model");
  expect_bad("query inside --model floor", "--point");
  expect_bad("query overlap --a floor --b ghost", "--b");
  expect_bad("query ray --from 0,1,0 --dir 0,-1,0 --world " + kWorlds + "broken/bad_kind.json",
             "dynamc");
  expect_bad("query", "");
}
