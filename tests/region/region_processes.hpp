#pragma once
// Region servers as processes for the region tests: two real vwserver binaries (VWSERVER_PATH),
// west and east, over a real nats-server, each with /metrics on its own HTTP port.
#include <arpa/inet.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <filesystem>
#include <memory>
#include <regex>
#include <string>
#include <thread>
#include <vector>

#include <gtest/gtest.h>

#include "region/nats_process.hpp"
#include "server_process.hpp"
#include "vw/world/world.hpp"

namespace vwtest {

inline int free_port() {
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

// GET `path` on 127.0.0.1:port: the whole reply ("" when nothing answers within 2 s).
inline std::string http_get(int port, const std::string& path) {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_port = htons(static_cast<std::uint16_t>(port));
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  std::string reply;
  if (::connect(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) == 0) {
    const std::string req =
        "GET " + path + " HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n";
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

inline std::string metrics(int port) {
  return http_get(port, "/metrics");
}

// The value of `name{region="..."}` in a /metrics reply, or -1.
inline double sample(const std::string& text, const std::string& name) {
  std::smatch m;
  if (!std::regex_search(text, m, std::regex(name + R"(\{region="[a-z]+"\} ([0-9.e+-]+))"))) {
    return -1;
  }
  return std::stod(m[1].str());
}

// vwservers, one per region name, serving `map` over `nats`, each with /metrics.
struct RegionGroup {
  std::vector<std::string> names;
  std::vector<std::unique_ptr<vwtest::ServerProcess>> servers;
  std::vector<int> http, tcp;  // each server's ports (TCP from its log)

  explicit RegionGroup(std::vector<std::string> region_names) : names(std::move(region_names)) {
    for (std::size_t r = 0; r < names.size(); ++r) {
      servers.push_back(std::make_unique<vwtest::ServerProcess>());
    }
    http.assign(names.size(), 0);
    tcp.assign(names.size(), 0);
  }

  // `extra` is appended to every command line; `no_db`: --no-db (else each region's database
  // beside the map).
  void start(const std::string& map, const vwtest::NatsServer& nats,
             const std::vector<std::string>& extra = {}, bool no_db = true) {
    for (std::size_t r = 0; r < names.size(); ++r) {
      http[r] = free_port();
      std::vector<std::string> args = {
          "--regions",  map, "--region",   names[r], "--nats",      nats.url(),
          "--tcp-port", "0", "--udp-port", "0",      "--http-port", std::to_string(http[r])};
      if (no_db) args.push_back("--no-db");
      args.insert(args.end(), extra.begin(), extra.end());
      ASSERT_TRUE(servers[r]->start(args, true));
    }
    for (std::size_t r = 0; r < names.size(); ++r) {
      auto port =
          servers[r]->wait_line(std::regex(R"(TCP 127\.0\.0\.1:(\d+))"), std::chrono::seconds(60));
      ASSERT_TRUE(port) << servers[r]->text;
      tcp[r] = std::stoi((*port)[1].str());
      ASSERT_TRUE(
          servers[r]->wait_line(std::regex("metrics and health on HTTP"), std::chrono::seconds(20)))
          << servers[r]->text;
    }
    // The region's lines come with its first tick.
    for (std::size_t r = 0; r < names.size(); ++r) {
      const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(20);
      while (sample(metrics(http[r]), "vw_region_owned_models") < 0) {
        ASSERT_LT(std::chrono::steady_clock::now(), deadline)
            << names[r] << " has no region metrics";
        std::this_thread::sleep_for(std::chrono::milliseconds(20));
      }
    }
  }
  // Sum of a metric over servers answering /metrics on `ports`; -1 when one does not answer.
  static double total_over(std::initializer_list<int> ports, const std::string& name) {
    double sum = 0;
    for (int port : ports) {
      const double v = sample(metrics(port), name);
      if (v < 0) return -1;
      sum += v;
    }
    return sum;
  }
  // Sum over every region of a metric; fails the test when one does not answer.
  double total(const std::string& name) {
    double sum = 0;
    for (std::size_t r = 0; r < names.size(); ++r) {
      const std::string text = metrics(http[r]);
      const double v = sample(text, name);
      EXPECT_GE(v, 0) << names[r] << " has no " << name << ":\n" << text;
      sum += v;
    }
    return sum;
  }
  // The owned models of every region, summed. The processes are read one after the other, so
  // a sample that falls inside a handoff's few milliseconds may count its body twice or not at
  // all: a loss or a double lasts, so the sum must come right within five samples 50 ms apart.
  double owned_models(std::size_t movable) {
    double owned = -1;
    for (int sample_no = 0; sample_no < 5 && owned != static_cast<double>(movable); ++sample_no) {
      if (sample_no > 0) std::this_thread::sleep_for(std::chrono::milliseconds(50));
      owned = total("vw_region_owned_models");
    }
    return owned;
  }
  // Every second for `seconds`: the owned models add up to `movable`, nothing refused.
  void check_ownership(int seconds, std::size_t movable) {
    for (int second = 0; second < seconds; ++second) {
      std::this_thread::sleep_for(std::chrono::seconds(1));
      EXPECT_EQ(owned_models(movable), static_cast<double>(movable)) << "second " << second;
      EXPECT_EQ(total("vw_region_bus_connected"), static_cast<double>(names.size()));
      EXPECT_EQ(total("vw_region_handoff_refused_total"), 0.0);
    }
  }
};

// West (x < 0) and east.
struct TwoRegions : RegionGroup {
  TwoRegions() : RegionGroup({"west", "east"}) {}
};

// The dynamic models of a world: what the regions' owned models must add up to.
inline std::size_t movable_models(const vw::World& world) {
  std::size_t n = 0;
  for (vw::ModelId id : world.models()) n += world.info(id)->kind == vw::ModelKind::Dynamic;
  return n;
}

// A fresh directory for one test process's files: `tag` ++ the PID, under the temp directory.
inline std::filesystem::path region_temp_dir(const std::string& tag) {
  const auto dir = std::filesystem::temp_directory_path() / (tag + std::to_string(::getpid()));
  std::filesystem::create_directories(dir);
  return dir;
}

// The end of a region map: the world split at x = 0 into west and east.
inline constexpr const char* kSplitAtZero = R"(, "margin": 1.0, "regions": [
    {"name": "west", "min": [-20, -20], "max": [0, 20]},
    {"name": "east", "min": [0, -20], "max": [20, 20]}]})";

}  // namespace vwtest
