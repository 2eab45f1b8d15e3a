// Finding a region or a world: GET /directory on any region server, or on a whole-world
// vwserver listed with --instance NAME, answers the directory bucket as JSON (every region and
// world, where clients reach it, whether it is served). Real vwserver processes over a real
// nats-server: two regions of the default world split at x = 0 and one whole world, "lobby".
#include <signal.h>

#include <chrono>
#include <filesystem>
#include <fstream>
#include <regex>
#include <thread>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "cli_runner.hpp"
#include "region/region_processes.hpp"
#include "vw/client/connection.hpp"

namespace {

// The JSON body of GET /directory on `port`, or null while it does not answer 200.
nlohmann::json directory(int port) {
  const std::string reply = vwtest::http_get(port, "/directory");
  const auto body = reply.find("\r\n\r\n");
  if (reply.rfind("HTTP/1.1 200", 0) != 0 || body == std::string::npos) return nullptr;
  return nlohmann::json::parse(reply.substr(body + 4), nullptr, false);
}

// The entry named `name` in the directory's `field` ("regions" or "worlds"), or null.
nlohmann::json entry(const nlohmann::json& d, const char* field, const std::string& name) {
  if (!d.is_object() || !d.contains(field)) return nullptr;
  for (const auto& e : d[field]) {
    if (e.value("name", "") == name) return e;
  }
  return nullptr;
}

TEST(RegionDirectory, RegionsAndWholeWorldsAreListedByNameWithTheirAddresses) {
  vwtest::NatsServer nats;
  VW_REQUIRE_NATS(nats);
  const auto dir = vwtest::region_temp_dir("vw-region-directory-");
  const std::string map = (dir / "split.json").string();
  std::ofstream(map) << R"({"scene": "default")" << vwtest::kSplitAtZero;
  vwtest::TwoRegions two;
  two.start(map, nats);
  const int lobby_http = vwtest::free_port();
  vwtest::ServerProcess lobby;
  ASSERT_TRUE(lobby.start({"--nats", nats.url(), "--instance", "lobby", "--tcp-port", "0",
                           "--udp-port", "0", "--http-port", std::to_string(lobby_http), "--no-db"},
                          true));
  auto port = lobby.wait_line(std::regex(R"(TCP 127\.0\.0\.1:(\d+))"), std::chrono::seconds(30));
  ASSERT_TRUE(port) << lobby.text;
  const std::string lobby_address = "127.0.0.1:" + (*port)[1].str();

  // Every server answers the whole directory (heartbeats are 1 s apart: bounded wait).
  for (int http : {two.http[0], two.http[1], lobby_http}) {
    nlohmann::json d;
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(10);
    while (std::chrono::steady_clock::now() < deadline) {
      d = directory(http);
      if (!entry(d, "worlds", "lobby").is_null() && !entry(d, "regions", "west").is_null() &&
          !entry(d, "regions", "east").is_null()) {
        break;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
    }
    ASSERT_FALSE(entry(d, "worlds", "lobby").is_null()) << "port " << http << ": " << d.dump();
    for (std::size_t r = 0; r < 2; ++r) {
      const auto e = entry(d, "regions", two.names[r]);
      ASSERT_FALSE(e.is_null()) << d.dump();
      EXPECT_EQ(e["address"], "127.0.0.1:" + std::to_string(two.tcp[r])) << d.dump();
      // Where a redirected web page opens its WebSocket: the same host, the HTTP port.
      EXPECT_EQ(e["web_address"], "127.0.0.1:" + std::to_string(two.http[r])) << d.dump();
      EXPECT_TRUE(e["serving"].get<bool>()) << d.dump();
    }
    EXPECT_EQ(entry(d, "worlds", "lobby")["address"], lobby_address) << d.dump();
    EXPECT_TRUE(entry(d, "worlds", "lobby")["serving"].get<bool>());
    EXPECT_TRUE(entry(d, "regions", "lobby").is_null()) << "a world is not a region";
    // A page whose own server died asks another region's: a cross-origin fetch.
    EXPECT_NE(vwtest::http_get(http, "/directory").find("\r\nAccess-Control-Allow-Origin: *\r\n"),
              std::string::npos);
  }
  // A second "lobby" while the first is served is refused, naming it.
  vwtest::ServerProcess second;
  ASSERT_TRUE(second.start({"--nats", nats.url(), "--instance", "lobby", "--tcp-port", "0",
                            "--udp-port", "0", "--no-db"},
                           true));
  EXPECT_EQ(second.wait_exit(std::chrono::seconds(30)), 1) << second.text;
  EXPECT_NE(second.text.find("--instance lobby: region lobby is already served by lobby@"),
            std::string::npos)
      << second.text;
  // A clean stop releases the name at once.
  ASSERT_EQ(::kill(lobby.pid, SIGTERM), 0);
  EXPECT_EQ(lobby.wait_exit(std::chrono::seconds(10)), 0) << lobby.text;
  const auto released = std::chrono::steady_clock::now() + std::chrono::seconds(10);
  nlohmann::json d;
  do {
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
    d = directory(two.http[0]);
  } while (std::chrono::steady_clock::now() < released &&
           !(entry(d, "worlds", "lobby").is_object() &&
             !entry(d, "worlds", "lobby")["serving"].get<bool>()));
  EXPECT_FALSE(entry(d, "worlds", "lobby")["serving"].get<bool>()) << d.dump();
  std::filesystem::remove_all(dir);
}

// vwclient's and vwbots' --directory HOST:PORT,...: each address as --server's, errors naming the
// flag.
TEST(RegionDirectory, DirectoryFlagListsParseAndErrorsNameTheFlag) {
  auto d = vw::client::ServerAddress::parse_list("127.0.0.1:9101,localhost:9102", "--directory");
  ASSERT_TRUE(d) << d.error().message;
  ASSERT_EQ(d->size(), 2u);
  EXPECT_EQ((*d)[0].str(), "127.0.0.1:9101");
  EXPECT_EQ((*d)[1].str(), "localhost:9102");
  for (const char* bad : {"", "127.0.0.1:9101,", "127.0.0.1:0", ":9101"}) {
    auto e = vw::client::ServerAddress::parse_list(bad, "--directory");
    ASSERT_FALSE(e) << bad;
    EXPECT_NE(e.error().message.find("--directory"), std::string::npos) << e.error().message;
  }
}

TEST(RegionDirectory, NatsWithoutRegionsOrAnInstanceIsRefused) {
  const auto r = vwtest::run(VWSERVER_PATH, "--nats nats://127.0.0.1:1 --no-db");
  EXPECT_EQ(r.status, 2);
  EXPECT_NE(r.err.find("--nats: needs --regions FILE or --instance NAME"), std::string::npos)
      << r.err;
}

}  // namespace
