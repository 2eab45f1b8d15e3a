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

TEST(RegionServers, TwoRegionsOwnEveryMovableModelOnceAndASecondOwnerIsRefused) {
  vwtest::NatsServer nats;
  VW_REQUIRE_NATS(nats);
  vw::World world;
  ASSERT_TRUE(vw::scenes::build_default_world(world));
  std::size_t movable = 0;
  for (vw::ModelId id : world.models()) movable += world.info(id)->kind == vw::ModelKind::Dynamic;
  const auto dir =
      std::filesystem::temp_directory_path() / ("vw-region-servers-" + std::to_string(::getpid()));
  std::filesystem::create_directories(dir);
  const std::string map = (dir / "split.json").string();
  std::ofstream(map) << R"({"scene": "default", "margin": 1.0, "regions": [
    {"name": "west", "min": [-20, -20], "max": [0, 20]},
    {"name": "east", "min": [0, -20], "max": [20, 20]}]})";
  const char* names[] = {"west", "east"};
  vwtest::ServerProcess servers[2];
  int http[2];
  for (int r = 0; r < 2; ++r) {
    http[r] = free_port();
    ASSERT_TRUE(servers[r].start(
        {"--regions", map, "--region", names[r], "--nats", nats.url(), "--tcp-port", "0",
         "--udp-port", "0", "--http-port", std::to_string(http[r]), "--no-db"},
        true));
  }
  for (auto& s : servers) {
    ASSERT_TRUE(s.wait_line(std::regex("metrics and health on HTTP"), std::chrono::seconds(20)))
        << s.text;
  }
  // Every second for 4 s: the two regions' owned models add up to the world's movable set.
  for (int second = 0; second < 4; ++second) {
    std::this_thread::sleep_for(std::chrono::seconds(1));
    double owned = 0;
    for (int r = 0; r < 2; ++r) {
      const std::string text = metrics(http[r]);
      const double o = sample(text, "vw_region_owned_models");
      ASSERT_GT(o, 0) << names[r] << ":\n" << text;
      owned += o;
      EXPECT_EQ(sample(text, "vw_region_bus_connected"), 1.0);
      EXPECT_EQ(sample(text, "vw_region_handoff_refused_total"), 0.0);
    }
    EXPECT_EQ(owned, static_cast<double>(movable)) << "second " << second;
  }
  // The models near x = 0 are ghosts on the other side.
  EXPECT_GT(
      sample(metrics(http[0]), "vw_region_ghosts") + sample(metrics(http[1]), "vw_region_ghosts"),
      0.0);
  vwtest::ServerProcess second;
  ASSERT_TRUE(second.start({"--regions", map, "--region", "west", "--nats", nats.url(),
                            "--tcp-port", "0", "--udp-port", "0", "--no-db"},
                           true));
  EXPECT_EQ(second.wait_exit(std::chrono::seconds(20)), 1);
  EXPECT_NE(second.text.find("already served by west@"), std::string::npos) << second.text;
  for (auto& s : servers) s.kill9();
  std::filesystem::remove_all(dir);
}

}  // namespace
