// The region tests' nats-server fixture (nats_process.hpp): it starts on a free loopback port
// with JetStream, answers the NATS protocol there, and is gone after stop().
#include <arpa/inet.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <string>

#include <gtest/gtest.h>

#include "nats_process.hpp"

namespace {

// The first line a NATS server sends on connect ("INFO {...}"), or "" when nothing answers.
std::string first_line_from(int port) {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_port = htons(static_cast<std::uint16_t>(port));
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  std::string line;
  if (::connect(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) == 0) {
    pollfd p{fd, POLLIN, 0};
    char buf[2048];
    while (line.find('\n') == std::string::npos && ::poll(&p, 1, 2000) > 0) {
      const ssize_t n = ::read(fd, buf, sizeof buf);
      if (n <= 0) break;
      line.append(buf, static_cast<std::size_t>(n));
    }
  }
  ::close(fd);
  return line.substr(0, line.find('\n'));
}

TEST(RegionNats, FixtureServesJetStreamOnAFreeLoopbackPortUntilStopped) {
  vwtest::NatsServer nats;
  VW_REQUIRE_NATS(nats);
  ASSERT_GT(nats.port(), 0);
  const std::string info = first_line_from(nats.port());
  EXPECT_EQ(info.rfind("INFO ", 0), 0u) << info;
  EXPECT_NE(info.find("\"jetstream\":true"), std::string::npos) << info;
  nats.stop();
  EXPECT_EQ(first_line_from(nats.port()), "");
}

}  // namespace
