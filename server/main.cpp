// vwserver: the authoritative world server. Starts on the embedded default world, or --world.
#include <cstdio>
#include <variant>

#include <spdlog/spdlog.h>

#include "vw/server/config.hpp"
#include "vw/server/server.hpp"

int main(int argc, char** argv) {
  auto parsed = vw::server::parse_command_line(argc, argv);
  if (auto* exit = std::get_if<vw::server::CommandLineExit>(&parsed)) {
    std::fputs((exit->message + "\n").c_str(), exit->status == 0 ? stdout : stderr);
    return exit->status;
  }
  const auto& config = std::get<vw::server::ServerConfig>(parsed);
  spdlog::set_level(spdlog::level::from_str(config.log_level));
  spdlog::flush_on(spdlog::level::info);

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
