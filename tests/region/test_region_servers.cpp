// Region servers as processes: two real vwserver binaries (VWSERVER_PATH) split the default
// world at x = 0 over a real nats-server. Every second, the regions' owned models (GET /metrics)
// add up to the world's movable models; a second server for a region already served is refused.
#include <arpa/inet.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <regex>
#include <thread>

#include <gtest/gtest.h>

#include "region/nats_process.hpp"
#include "server_process.hpp"
#include "vw/world/scenes.hpp"
#include "vw/world/world.hpp"

namespace {

int free_port() {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  ::bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof a);
  socklen_t len = sizeof a;
  ::getsockname(fd, reinterpret_cast<sockaddr*>(&a), &len);
  ::close(fd);
  return ntohs(a.sin_port);
}

// GET /metrics on 127.0.0.1:port ("" when nothing answers within 2 s).
std::string metrics(int port) {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_port = htons(static_cast<std::uint16_t>(port));
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  std::string reply;
  if (::connect(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) == 0) {
    const std::string req = "GET /metrics HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n";
    if (::write(fd, req.data(), req.size()) == static_cast<ssize_t>(req.size())) {
      pollfd p{fd, POLLIN, 0};
      char buf[8192];
      while (::poll(&p, 1, 2000) > 0) {
        const ssize_t n = ::read(fd, buf, sizeof buf);
        if (n <= 0) break;
        reply.append(buf, static_cast<std::size_t>(n));
      }
    }
  }
  ::close(fd);
  return reply;
}

// The value of `name{region="..."}` in a /metrics reply, or -1.
double sample(const std::string& text, const std::string& name) {
  std::smatch m;
  if (!std::regex_search(text, m, std::regex(name + R"(\{region="[a-z]+"\} ([0-9.e+-]+))"))) {
    return -1;
  }
  return std::stod(m[1].str());
}

// Two vwservers, west (x < 0) and east, serving `map` over `nats`, each with /metrics.
struct TwoRegions {
  vwtest::ServerProcess servers[2];
  int http[2] = {0, 0};
  static constexpr const char* kNames[2] = {"west", "east"};

  void start(const std::string& map, const vwtest::NatsServer& nats) {
    for (int r = 0; r < 2; ++r) {
      http[r] = free_port();
      ASSERT_TRUE(servers[r].start(
          {"--regions", map, "--region", kNames[r], "--nats", nats.url(), "--tcp-port", "0",
           "--udp-port", "0", "--http-port", std::to_string(http[r]), "--no-db"},
          true));
    }
    for (auto& s : servers) {
      ASSERT_TRUE(s.wait_line(std::regex("metrics and health on HTTP"), std::chrono::seconds(20)))
          << s.text;
    }
  }
  // Sum over both regions of a metric; fails the test when one does not answer.
  double total(const std::string& name) {
    double sum = 0;
    for (int r = 0; r < 2; ++r) {
      const std::string text = metrics(http[r]);
      const double v = sample(text, name);
      EXPECT_GE(v, 0) << kNames[r] << " has no " << name << ":\n" << text;
      sum += v;
    }
    return sum;
  }
  // Every second for `seconds`: the owned models add up to `movable`, nothing refused.
  void check_ownership(int seconds, std::size_t movable) {
    for (int second = 0; second < seconds; ++second) {
      std::this_thread::sleep_for(std::chrono::seconds(1));
      // The two processes are read one after the other, so a sample that falls inside a
      // handoff's few milliseconds may count its body twice or not at all: a loss or a double
      // lasts, so the sum must come right within five samples 50 ms apart.
      double owned = -1;
      for (int sample_no = 0; sample_no < 5 && owned != static_cast<double>(movable); ++sample_no) {
        if (sample_no > 0) std::this_thread::sleep_for(std::chrono::milliseconds(50));
        owned = total("vw_region_owned_models");
      }
      EXPECT_EQ(owned, static_cast<double>(movable)) << "second " << second;
      EXPECT_EQ(total("vw_region_bus_connected"), 2.0);
      EXPECT_EQ(total("vw_region_handoff_refused_total"), 0.0);
    }
  }
};

std::filesystem::path temp_dir() {
  const auto dir =
      std::filesystem::temp_directory_path() / ("vw-region-servers-" + std::to_string(::getpid()));
  std::filesystem::create_directories(dir);
  return dir;
}

constexpr const char* kSplitAtZero = R"(, "margin": 1.0, "regions": [
    {"name": "west", "min": [-20, -20], "max": [0, 20]},
    {"name": "east", "min": [0, -20], "max": [20, 20]}]})";

TEST(RegionServers, TwoRegionsOwnEveryMovableModelOnceAndASecondOwnerIsRefused) {
  vwtest::NatsServer nats;
  VW_REQUIRE_NATS(nats);
  vw::World world;
  ASSERT_TRUE(vw::scenes::build_default_world(world));
  std::size_t movable = 0;
  for (vw::ModelId id : world.models()) movable += world.info(id)->kind == vw::ModelKind::Dynamic;
  const auto dir = temp_dir();
  const std::string map = (dir / "split.json").string();
  std::ofstream(map) << R"({"scene": "default")" << kSplitAtZero;
  TwoRegions two;
  two.start(map, nats);
  two.check_ownership(4, movable);
  // The models near x = 0 are ghosts on the other side.
  EXPECT_GT(two.total("vw_region_ghosts"), 0.0);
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
  EXPECT_GE(in, 1.0) << two.servers[0].text;
  EXPECT_GE(out, in - 2);  // a Done or two may still be on its way
  EXPECT_EQ(two.total("vw_region_handoffs_failed_total"), 0.0);
  std::printf("ball handoffs in 4 s: %.0f\n", in);
  std::filesystem::remove_all(dir);
}

}  // namespace
