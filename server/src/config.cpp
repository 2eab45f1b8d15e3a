#include "vw/server/config.hpp"

#include <CLI/CLI.hpp>

namespace vw::server {

std::variant<ServerConfig, CommandLineExit> parse_command_line(int argc, const char* const* argv) {
  ServerConfig c;
  CLI::App app{"vwserver: the authoritative VR world server (TCP sessions, UDP snapshots)",
               "vwserver"};
  app.add_option("--world", c.world_file,
                 "World file (JSON, docs/WORLD_FORMAT.md); default: "
                 "the embedded default world")
      ->check(CLI::ExistingFile);
  app.add_option("--tcp-port", c.tcp_port, "TCP port for sessions (0: ephemeral)")
      ->capture_default_str();
  app.add_option("--udp-port", c.udp_port, "UDP port for snapshots and inputs (0: ephemeral)")
      ->capture_default_str();
  app.add_flag("--bind-all", c.bind_all, "Listen on 0.0.0.0 instead of 127.0.0.1");
  app.add_option("--log-level", c.log_level, "trace, debug, info, warn, error, critical or off")
      ->check(CLI::IsMember({"trace", "debug", "info", "warn", "error", "critical", "off"}))
      ->capture_default_str();
  app.add_option("--tick-rate", c.tick_rate, "Simulation ticks per second")
      ->check(CLI::Range(30, 120))
      ->capture_default_str();
  app.add_flag("--tcp-only", c.tcp_only, "No UDP: stream snapshots over TCP to every client");
  app.add_option("--max-clients", c.max_clients, "Sessions at once; more are refused")
      ->check(CLI::Range(1, 4096))
      ->capture_default_str();
  app.add_option("--stats-interval", c.stats_interval, "Seconds between stats lines (0: none)")
      ->check(CLI::Range(0.0, 3600.0))
      ->capture_default_str();
  app.add_option("--timeout", c.timeout, "Seconds without traffic before a client is dropped")
      ->check(CLI::Range(0.5, 3600.0))
      ->capture_default_str();
  try {
    app.parse(argc, argv);
  } catch (const CLI::CallForHelp&) {
    return CommandLineExit{0, app.help()};
  } catch (const CLI::ParseError& e) {
    return CommandLineExit{2,
                           std::string("vwserver: ") + e.what() + "\nRun with --help for usage."};
  }
  return c;
}

}  // namespace vw::server
