// The region map (server/include/vw/server/region/region_map.hpp): reading, the errors that name
// the file, region and field, and ownership by centre (half-open boxes, nearest outside).
#include <filesystem>
#include <fstream>
#include <string>

#include <gtest/gtest.h>

#include "vw/server/config.hpp"
#include "vw/server/region/region_map.hpp"

namespace {

using vw::Vec3;
using vw::server::region::read_region_map;

class RegionMapFile : public ::testing::Test {
 protected:
  std::filesystem::path dir =
      std::filesystem::temp_directory_path() / ("vw-region-map-" + std::to_string(::getpid()));
  void SetUp() override { std::filesystem::create_directories(dir); }
  void TearDown() override { std::filesystem::remove_all(dir); }
  std::string write(const std::string& text, const std::string& name = "map.json") {
    const auto p = (dir / name).string();
    std::ofstream(p) << text;
    return p;
  }
  // The error of reading `text` as a map ("" when it reads).
  std::string error_of(const std::string& text) {
    auto m = read_region_map(write(text));
    return m ? "" : m.error().message;
  }
};

constexpr const char* kThree = R"({"scene": "large", "margin": 1.5, "regions": [
  {"name": "west", "min": [-20, -20], "max": [-6, 20]},
  {"name": "centre", "min": [-6, -20], "max": [6, 20]},
  {"name": "east", "min": [6, -20], "max": [20, 20]}]})";

TEST_F(RegionMapFile, ReadsRegionsAndGivesEachCentreExactlyOneOwner) {
  auto map = read_region_map(write(kThree));
  ASSERT_TRUE(map) << map.error().message;
  ASSERT_EQ(map->regions.size(), 3u);
  EXPECT_EQ(map->scene, "large");
  EXPECT_FLOAT_EQ(map->margin, 1.5f);
  EXPECT_EQ(map->owner_of(Vec3(-10, 1, 0)), 0u);
  EXPECT_EQ(map->owner_of(Vec3(0, 1, 0)), 1u);
  // On the shared border x = 6 the centre belongs to the region whose min it is.
  EXPECT_EQ(map->owner_of(Vec3(6, 1, 0)), 2u);
  EXPECT_EQ(map->owner_of(Vec3(5.999f, 1, 0)), 1u);
  // Outside the tiled rectangle: the nearest region.
  EXPECT_EQ(map->owner_of(Vec3(40, 1, 0)), 2u);
  EXPECT_EQ(map->owner_of(Vec3(0, 1, -50)), 1u);
  EXPECT_EQ(map->owner_of(Vec3(-30, -5, 30)), 0u);
  // Ghost targets: only neighbours within the margin.
  EXPECT_EQ(map->near(1, Vec3(5, 0, 0)), (std::vector<std::size_t>{2}));
  EXPECT_EQ(map->near(1, Vec3(0, 0, 0)), (std::vector<std::size_t>{}));
  EXPECT_EQ(map->near(0, Vec3(-7, 0, 0)), (std::vector<std::size_t>{1}));
  EXPECT_EQ(map->neighbours(0), (std::vector<std::size_t>{1}));
  EXPECT_EQ(map->neighbours(1), (std::vector<std::size_t>{0, 2}));
  ASSERT_TRUE(map->find("east"));
  EXPECT_EQ(*map->find("east"), 2u);
}

TEST_F(RegionMapFile, UnknownRegionNameListsTheMapsNames) {
  auto map = read_region_map(write(kThree));
  ASSERT_TRUE(map);
  auto r = map->find("north");
  ASSERT_FALSE(r);
  EXPECT_NE(r.error().message.find("--region north"), std::string::npos) << r.error().message;
  EXPECT_NE(r.error().message.find("west, centre, east"), std::string::npos) << r.error().message;
}

TEST_F(RegionMapFile, WorldFileIsResolvedAgainstTheMapsDirectory) {
  write("{}", "room.json");
  auto map = read_region_map(write(R"({"world": "room.json", "regions": [
    {"name": "all", "min": [-10, -10], "max": [10, 10]}]})"));
  ASSERT_TRUE(map) << map.error().message;
  EXPECT_EQ(map->world_file, (dir / "room.json").string());
  EXPECT_FLOAT_EQ(map->margin, 2.0f);  // the default
}

TEST_F(RegionMapFile, ErrorsNameTheFileTheRegionAndTheField) {
  const std::string box = R"("min": [0, 0], "max": [10, 10])";
  struct Case {
    std::string text, expected;
  } cases[] = {
      {"[", "not valid JSON"},
      {R"({"scene": "large"})", "field \"regions\""},
      {R"({"regions": [{"name": "a", )" + box + "}]}", "exactly one of \"world\""},
      {R"({"scene": "huge", "regions": [{"name": "a", )" + box + "}]}", "field \"scene\""},
      {R"({"world": "nowhere.json", "regions": [{"name": "a", )" + box + "}]}",
       "nowhere.json is not a file"},
      {R"({"scene": "large", "margn": 1, "regions": []})", "field \"margn\": unknown key"},
      {R"({"scene": "large", "margin": -1, "regions": [{"name": "a", )" + box + "}]}",
       "field \"margin\""},
      {R"({"scene": "large", "regions": [{"name": "a.b", )" + box + "}]}", "is not a region name"},
      {R"({"scene": "large", "regions": [{"name": "a", "min": [0, 0]}]})",
       "region \"a\": field \"max\": missing"},
      {R"({"scene": "large", "regions": [{"name": "a", "min": [0, 0], "max": [10, "z"]}]})",
       "region \"a\": field \"max\": expected [x, z]"},
      {R"({"scene": "large", "regions": [{"name": "a", "min": [0, 0], "max": [10, 0]}]})",
       "region \"a\": field \"max\": [10, 0] must exceed"},
      {R"({"scene": "large", "regions": [{"name": "a", "min": [0, 0], "max": [1, 1], "y": 2}]})",
       "region \"a\": field \"y\": unknown key"},
      {R"({"scene": "large", "regions": [{"name": "a", )" + box +
           R"(}, {"name": "a", "min": [10, 0], "max": [20, 10]}]})",
       "region \"a\": field \"name\": used twice"},
      {R"({"scene": "large", "regions": [{"name": "a", )" + box +
           R"(}, {"name": "b", "min": [9, 0], "max": [20, 10]}]})",
       "region \"b\" overlaps region \"a\""},
      {R"({"scene": "large", "regions": [{"name": "a", )" + box +
           R"(}, {"name": "b", "min": [10, 0], "max": [20, 5]}]})",
       "leave a gap of 50 m^2"},
      {R"({"scene": "large", "regions": [{"name": "a", )" + box +
           R"(}, {"name": "b", "min": [11, 0], "max": [20, 10]}]})",
       "leave a gap of 10 m^2"},
  };
  for (const auto& c : cases) {
    const std::string e = error_of(c.text);
    EXPECT_NE(e.find(c.expected), std::string::npos) << c.text << "\n  gave: " << e;
    EXPECT_NE(e.find("map.json"), std::string::npos) << e;
  }
}

// vwserver --regions FILE --region NAME --nats URL: the map names the world and the database.
TEST_F(RegionMapFile, CommandLineTakesTheWorldFromTheMapAndRefusesContradictions) {
  const std::string path = write(kThree);
  auto parse = [](std::vector<std::string> args) {
    args.insert(args.begin(), "vwserver");
    std::vector<const char*> argv;
    for (const auto& a : args) argv.push_back(a.c_str());
    return vw::server::parse_command_line(static_cast<int>(argv.size()), argv.data());
  };
  auto ok = parse({"--regions", path, "--region", "east", "--nats", "nats://127.0.0.1:4333"});
  ASSERT_TRUE(std::holds_alternative<vw::server::ServerConfig>(ok))
      << std::get<vw::server::CommandLineExit>(ok).message;
  const auto& c = std::get<vw::server::ServerConfig>(ok);
  EXPECT_EQ(c.scene, "large");
  EXPECT_EQ(c.region, "east");
  EXPECT_EQ(c.nats_url, "nats://127.0.0.1:4333");
  EXPECT_EQ(c.db_path, (dir / "map.east.state.db").string());
  auto message = [&](std::vector<std::string> args) {
    auto r = parse(std::move(args));
    auto* e = std::get_if<vw::server::CommandLineExit>(&r);
    return e ? std::to_string(e->status) + " " + e->message : std::string("accepted");
  };
  EXPECT_NE(message({"--regions", path, "--region", "north"}).find("2 vwserver: --region north"),
            std::string::npos);
  EXPECT_NE(message({"--regions", path}).find("needs --region NAME"), std::string::npos);
  EXPECT_NE(message({"--regions", path, "--region", "east", "--scene", "default"})
                .find("drop --world and --scene"),
            std::string::npos);
  EXPECT_NE(message({"--region", "east"}).find("requires --regions"), std::string::npos)
      << message({"--region", "east"});
}

TEST(RegionMap, TheDocumentedThreeRegionMapOfTheLargeWorldReads) {
  auto map = read_region_map(std::string(VW_DOCS_DIR) + "/regions/large-3.json");
  ASSERT_TRUE(map) << map.error().message;
  EXPECT_EQ(map->regions.size(), 3u);
}

}  // namespace
