// vwserver: the authoritative world server. Starts on the embedded default world, or --world.
#include <atomic>
#include <csignal>
#include <cstdio>
#include <variant>

#include <spdlog/spdlog.h>

#include "vw/server/config.hpp"
#include "vw/server/region/standby.hpp"
#include "vw/server/server.hpp"

namespace {

std::atomic<bool> standby_stop{false};

// --standby: waits for a lapsed region, then `config` serves it (from its database).
bool take_a_region(vw::server::ServerConfig& config) {
  std::signal(SIGTERM, [](int) { standby_stop = true; });
  std::signal(SIGINT, [](int) { standby_stop = true; });
  vw::server::region::StandbyConfig sc;
  sc.map_file = config.regions_file;
  sc.region = config.region;
  sc.nats_url = config.nats_url;
  sc.address = config.public_addresses.empty()
                   ? config.bind_address() + ":" + std::to_string(config.tcp_port)
                   : config.public_addresses.front();
  auto won = vw::server::region::wait_and_claim(sc, standby_stop);
  std::signal(SIGTERM, SIG_DFL);
  std::signal(SIGINT, SIG_DFL);
  if (!won) {
    spdlog::error("{}", won.error().message);
    return false;
  }
  config.region = *won;
  if (config.standby_restore) config.db_path = vw::server::default_db_path(config);
  return true;
}

}  // namespace

int main(int argc, char** argv) {
  auto parsed = vw::server::parse_command_line(argc, argv);
  if (auto* exit = std::get_if<vw::server::CommandLineExit>(&parsed)) {
    std::fputs((exit->message + "\n").c_str(), exit->status == 0 ? stdout : stderr);
    return exit->status;
  }
  auto& config = std::get<vw::server::ServerConfig>(parsed);
  spdlog::set_level(spdlog::level::from_str(config.log_level));
  spdlog::flush_on(spdlog::level::info);
  if (config.standby && !take_a_region(config)) return 1;

  auto loaded = vw::server::load_world(config);
  if (!loaded) {
    spdlog::error("cannot load the world: {}", loaded.error().message);
    return 1;
  }
  auto server =
      vw::server::Server::create(config, std::move(loaded->world), std::move(loaded->scene));
  if (!server) {
    spdlog::error("cannot start: {}", server.error().message);
    return 1;
  }
  (*server)->run();
  return 0;
}
