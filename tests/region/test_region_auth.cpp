// Region servers over an authenticated bus: nats-server --user vw --pass <password> (a real
// process on loopback). A region server with wrong or missing credentials exits at start with
// an error naming --nats (its password hidden) and VW_NATS_CREDS; two region servers given the
// credentials in VW_NATS_CREDS (so they are not on the command line) serve the default world
// split at x = 0 with every movable model owned once and border ghosts flowing over the bus.
#include <cstdlib>
#include <fstream>
#include <string>

#include <gtest/gtest.h>

#include "region/region_processes.hpp"
#include "vw/server/region/bus.hpp"
#include "vw/world/scenes.hpp"
#include "vw/world/world.hpp"

namespace {

constexpr const char* kUser = "vw";
constexpr const char* kPassword = "s3cret-pass";

// VW_NATS_CREDS for the vwservers this process starts (they inherit the environment), unset
// again at the end of the scope.
struct CredsInEnvironment {
  explicit CredsInEnvironment(const std::string& value) {
    ::setenv(vw::server::region::kNatsCredsEnv, value.c_str(), 1);
  }
  ~CredsInEnvironment() { ::unsetenv(vw::server::region::kNatsCredsEnv); }
  CredsInEnvironment(const CredsInEnvironment&) = delete;
  CredsInEnvironment& operator=(const CredsInEnvironment&) = delete;
};

std::string split_default_world() {
  const auto dir = vwtest::region_temp_dir("vw-region-auth-");
  const std::string map = (dir / "split.json").string();
  std::ofstream(map) << R"({"scene": "default")" << vwtest::kSplitAtZero;
  return map;
}

// vwserver for west over `url`: its exit status (-1: still running after 20 s) and output.
std::pair<int, std::string> start_west(const std::string& map, const std::string& url) {
  vwtest::ServerProcess west;
  EXPECT_TRUE(
      west.start({"--regions", map, "--region", "west", "--nats", url, "--tcp-port", "0",
                  "--udp-port", "0", "--http-port", std::to_string(vwtest::free_port()), "--no-db"},
                 true));
  const int status = west.wait_exit(std::chrono::seconds(20));
  west.read_some(0);
  return {status, west.text};
}

TEST(RegionAuth, WrongOrMissingCredentialsStopTheServerWithAnErrorNamingTheFlag) {
  vwtest::NatsServer nats;
  nats.require_user(kUser, kPassword);
  VW_REQUIRE_NATS(nats);
  const std::string map = split_default_world();

  const auto [wrong, wrong_text] = start_west(map, nats.url_with(kUser, "not-the-password"));
  EXPECT_NE(wrong, 0) << wrong_text;
  EXPECT_NE(wrong, -1) << "still running with wrong credentials:\n" << wrong_text;
  EXPECT_NE(wrong_text.find("refused the URL's user and password"), std::string::npos)
      << wrong_text;
  EXPECT_NE(wrong_text.find("--nats nats://vw:***@127.0.0.1:"), std::string::npos) << wrong_text;
  EXPECT_EQ(wrong_text.find("not-the-password"), std::string::npos) << "the password is shown";

  const auto [none, none_text] = start_west(map, nats.url());
  EXPECT_NE(none, 0) << none_text;
  EXPECT_NE(none, -1) << none_text;
  EXPECT_NE(none_text.find("refused to connect without credentials"), std::string::npos)
      << none_text;
  EXPECT_NE(none_text.find("VW_NATS_CREDS"), std::string::npos) << none_text;

  CredsInEnvironment creds(std::string(kUser) + ":wrong-too");
  const auto [env, env_text] = start_west(map, nats.url());
  EXPECT_NE(env, 0) << env_text;
  EXPECT_NE(env, -1) << env_text;
  EXPECT_NE(env_text.find("refused the credentials in VW_NATS_CREDS"), std::string::npos)
      << env_text;
  EXPECT_EQ(env_text.find("wrong-too"), std::string::npos) << "the password is shown";
  std::filesystem::remove_all(std::filesystem::path(map).parent_path());
}

TEST(RegionAuth, TwoRegionsServeOverAnAuthenticatedBusWithCredentialsFromTheEnvironment) {
  vwtest::NatsServer nats;
  nats.require_user(kUser, kPassword);
  VW_REQUIRE_NATS(nats);
  vw::World world;
  ASSERT_TRUE(vw::scenes::build_default_world(world));
  const std::size_t movable = vwtest::movable_models(world);
  const std::string map = split_default_world();
  CredsInEnvironment creds(std::string(kUser) + ":" + kPassword);
  vwtest::TwoRegions two;
  two.start(map, nats);  // nats.url(): no credentials on the command line
  two.check_ownership(2, movable);
  EXPECT_GT(two.total("vw_region_ghosts"), 0.0);  // border traffic over the bus
  for (auto& server : two.servers) {
    server->read_some(0);
    EXPECT_EQ(server->text.find(kPassword), std::string::npos) << "the password is logged";
  }
  std::filesystem::remove_all(std::filesystem::path(map).parent_path());
}

}  // namespace
