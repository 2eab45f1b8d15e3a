// The HTTP listener under attack, over real loopback sockets: 40 slowloris connections that
// trickle bytes (and come back when closed) and a flood of connections, half idle and half
// sending a whole request but never reading or closing, while 20 probes of GET /healthz must
// each get 200. And --http-bind: the listener's own address.
#include <arpa/inet.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <chrono>
#include <cstdio>
#include <deque>
#include <string>
#include <thread>
#include <vector>

#include <gtest/gtest.h>

#include "test_server_world.hpp"

#include "vw/server/config.hpp"
#include "vw/server/http.hpp"

namespace {

using Clock = std::chrono::steady_clock;
using namespace std::chrono_literals;

// A TCP connection to address:port, or -1.
int connect_to(const char* address, std::uint16_t port) {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  if (fd < 0) return -1;
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_port = htons(port);
  ::inet_pton(AF_INET, address, &a.sin_addr);
  if (::connect(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0) {
    ::close(fd);
    return -1;
  }
  return fd;
}

// One GET /healthz: the status (0: no response within the timeout) and how long it took.
struct Probe {
  int status = 0;
  double ms = 0;
};
Probe probe_health(const char* address, std::uint16_t port, std::chrono::milliseconds timeout) {
  const auto t0 = Clock::now();
  Probe out;
  const int fd = connect_to(address, port);
  if (fd < 0) return out;
  const std::string req = "GET /healthz HTTP/1.1\r\nHost: probe\r\n\r\n";
  ::send(fd, req.data(), req.size(), MSG_NOSIGNAL);
  std::string got;
  char buf[512];
  const auto deadline = t0 + timeout;
  for (;;) {
    const auto left =
        std::chrono::duration_cast<std::chrono::milliseconds>(deadline - Clock::now());
    if (left.count() <= 0) break;
    pollfd p{fd, POLLIN, 0};
    if (::poll(&p, 1, static_cast<int>(left.count())) <= 0) break;
    const ssize_t n = ::recv(fd, buf, sizeof buf, 0);
    if (n <= 0) break;
    got.append(buf, static_cast<std::size_t>(n));
  }
  ::close(fd);
  if (got.starts_with("HTTP/1.1 ")) out.status = std::atoi(got.c_str() + 9);
  out.ms = std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
  return out;
}

// The attacker, on its own thread: `slow` connections each sending a request head one byte per
// 100 ms (reconnecting whenever the server closes one), and connections opened one per
// millisecond, every second one sending a whole GET /metrics and never reading the answer or
// closing, at most `idle_open` held (the oldest closed beyond that). Bounded by stop().
class Attacker {
 public:
  Attacker(std::uint16_t port, int slow, std::size_t idle_open)
      : port_(port), idle_open_(idle_open), slow_(static_cast<std::size_t>(slow)) {
    thread_ = std::thread([this] { run(); });
  }
  ~Attacker() { stop(); }
  void stop() {
    stop_ = true;
    if (thread_.joinable()) thread_.join();
    for (Slow& s : slow_) {
      if (s.fd >= 0) ::close(s.fd);
    }
    for (int fd : idle_) ::close(fd);
    idle_.clear();
  }
  std::size_t slow_reconnects() const { return slow_reconnects_; }
  std::size_t idle_opened() const { return idle_opened_; }
  std::size_t slow_bytes() const { return slow_bytes_; }

 private:
  struct Slow {
    int fd = -1;
    std::size_t sent = 0;
  };
  static constexpr std::string_view kHead = "GET /healthz HTTP/1.1\r\nHost: x\r\nX-Pad: ";
  static constexpr std::string_view kWhole = "GET /metrics HTTP/1.1\r\nHost: x\r\n\r\n";

  void open_slow(Slow& s) {
    if (s.fd >= 0) ::close(s.fd);
    s.fd = connect_to("127.0.0.1", port_);
    s.sent = 0;
    if (s.fd >= 0) ::fcntl(s.fd, F_SETFL, O_NONBLOCK);
  }
  void run() {
    for (Slow& s : slow_) open_slow(s);
    auto next_byte = Clock::now();
    const auto give_up = Clock::now() + 60s;  // a bound even if stop() never comes
    while (!stop_ && Clock::now() < give_up) {
      const int fd = connect_to("127.0.0.1", port_);
      if (fd >= 0) {
        if (idle_opened_++ % 2 == 1) ::send(fd, kWhole.data(), kWhole.size(), MSG_NOSIGNAL);
        idle_.push_back(fd);
      }
      while (idle_.size() > idle_open_) {
        ::close(idle_.front());
        idle_.pop_front();
      }
      if (Clock::now() >= next_byte) {
        next_byte += 100ms;
        for (Slow& s : slow_) {
          char ch;
          const ssize_t r = s.fd >= 0 ? ::recv(s.fd, &ch, 1, MSG_DONTWAIT) : 0;
          const bool closed = s.fd < 0 || r == 0 || (r < 0 && errno != EAGAIN);
          const char byte = s.sent < kHead.size() ? kHead[s.sent] : 'x';
          if (closed || ::send(s.fd, &byte, 1, MSG_NOSIGNAL) != 1) {
            ++slow_reconnects_;
            open_slow(s);
            continue;
          }
          ++s.sent;
          ++slow_bytes_;
        }
      }
      std::this_thread::sleep_for(1ms);
    }
  }

  std::uint16_t port_;
  std::size_t idle_open_;
  std::vector<Slow> slow_;
  std::deque<int> idle_;
  std::atomic<bool> stop_{false};
  std::atomic<std::size_t> slow_reconnects_{0}, idle_opened_{0}, slow_bytes_{0};
  std::thread thread_;
};

std::unique_ptr<vw::server::Server> start_with_http(std::string bind = "127.0.0.1") {
  vw::server::ServerConfig config;
  config.http_port = 0;
  config.http_bind = std::move(bind);
  return vwtest::start_server(config);
}

bool wait_healthy(const char* address, std::uint16_t port) {
  const auto deadline = Clock::now() + 5s;
  while (Clock::now() < deadline) {
    if (probe_health(address, port, 1000ms).status == 200) return true;
    std::this_thread::sleep_for(20ms);
  }
  return false;
}

TEST(HttpHardening, HealthAnswersUnderSlowlorisAndAConnectionFlood) {
  auto server = start_with_http();
  ASSERT_TRUE(server);
  const std::uint16_t port = server->http_port();
  ASSERT_TRUE(wait_healthy("127.0.0.1", port));
  // More connections held than the listener takes at once, so it is full throughout.
  Attacker attack(port, 40, vw::server::http::kMaxConnections + 300);
  // Past the head deadline, so the slowloris connections have been cut and come back.
  std::this_thread::sleep_for(
      std::chrono::duration<double>(vw::server::http::kHeaderTimeoutSeconds + 0.5));
  std::vector<double> ms;
  int answered = 0;
  for (int i = 0; i < 20; ++i) {
    const Probe p = probe_health("127.0.0.1", port, 3000ms);
    if (p.status == 200) ++answered;
    ms.push_back(p.ms);
    std::this_thread::sleep_for(100ms);
  }
  const std::size_t idle = attack.idle_opened(), reconnects = attack.slow_reconnects();
  attack.stop();
  std::sort(ms.begin(), ms.end());
  std::printf(
      "healthz under attack: %d of 20 answered 200; latency min %.2f ms, median %.2f ms, max "
      "%.2f ms; attack: %zu connections opened (half idle, half unclosed requests), 40 slowloris "
      "connections sent %zu bytes and "
      "were reconnected %zu times\n",
      answered, ms.front(), ms[ms.size() / 2], ms.back(), idle, attack.slow_bytes(), reconnects);
  EXPECT_EQ(answered, 20);
  EXPECT_GT(idle, vw::server::http::kMaxConnections) << "the flood never filled the listener";
  EXPECT_GE(reconnects, 40u) << "the head deadline never cut the slowloris connections";
  EXPECT_GT(server->stats().http_refused, 0u) << "the listener was never full";
  EXPECT_TRUE(wait_healthy("127.0.0.1", port));
}

TEST(HttpHardening, HttpBindChoosesTheListenersAddress) {
  // Another loopback address: served there, not on 127.0.0.1.
  auto server = start_with_http("127.0.0.2");
  ASSERT_TRUE(server);
  const std::uint16_t port = server->http_port();
  ASSERT_TRUE(wait_healthy("127.0.0.2", port));
  EXPECT_EQ(probe_health("127.0.0.1", port, 500ms).status, 0);
  // A bad address is an error naming the flag.
  vw::server::ServerConfig bad;
  bad.http_port = 0;
  bad.http_bind = "not-an-address";
  bad.tcp_port = bad.udp_port = 0;
  auto world = std::make_unique<vw::World>();
  auto scene = vwtest::build_wall_and_ball(*world, 6, "test");
  auto s = vw::server::Server::create(bad, std::move(world), scene, {.handle_signals = false});
  ASSERT_FALSE(s);
  EXPECT_NE(s.error().message.find("--http-bind"), std::string::npos) << s.error().message;
}

TEST(HttpHardening, HttpBindFlagDefaultsToLoopback) {
  auto parse = [](std::vector<const char*> args) {
    args.insert(args.begin(), "vwserver");
    return vw::server::parse_command_line(static_cast<int>(args.size()), args.data());
  };
  auto all = parse({"--bind-all", "--insecure-open", "--http-port", "9100", "--no-db"});
  ASSERT_TRUE(std::holds_alternative<vw::server::ServerConfig>(all));
  EXPECT_EQ(std::get<vw::server::ServerConfig>(all).http_bind, "127.0.0.1");
  EXPECT_EQ(std::get<vw::server::ServerConfig>(all).bind_address(), "0.0.0.0");
  auto moved = parse({"--http-port", "9100", "--http-bind", "0.0.0.0", "--no-db"});
  ASSERT_TRUE(std::holds_alternative<vw::server::ServerConfig>(moved));
  EXPECT_EQ(std::get<vw::server::ServerConfig>(moved).http_bind, "0.0.0.0");
  auto alone = parse({"--http-bind", "127.0.0.1", "--no-db"});  // nothing to bind without a port
  ASSERT_TRUE(std::holds_alternative<vw::server::CommandLineExit>(alone));
  EXPECT_NE(std::get<vw::server::CommandLineExit>(alone).message.find("--http-port"),
            std::string::npos);
}

}  // namespace
