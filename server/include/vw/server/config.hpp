#pragma once
// The server's settings, from the command line (vwserver --help) or set directly by tests.

#include <cstdint>
#include <optional>
#include <string>
#include <variant>

namespace vw::server {

struct ServerConfig {
  std::string world_file;         // empty: the embedded default world
  std::uint16_t tcp_port = 7777;  // 0: ephemeral (the bound port is logged)
  std::uint16_t udp_port = 7777;  // 0: ephemeral
  bool bind_all = false;          // false: 127.0.0.1 only
  std::string log_level = "info";
  int tick_rate = 60;     // Hz, 30..120
  bool tcp_only = false;  // no UDP socket; snapshots go over TCP for everyone
  int max_clients = 64;
  double stats_interval = 5.0;  // s between stats lines; 0 disables them
  double timeout = 10.0;        // s without traffic before a client is dropped
  double hello_timeout = 5.0;   // s from accept to Hello
  int max_catch_up = 4;         // steps run at most per pump when late; the rest are dropped
  std::string bind_address() const { return bind_all ? "0.0.0.0" : "127.0.0.1"; }
};

// Either settings to run with, or an exit: status and what to print (help text on stdout for
// status 0, an error naming the flag on stderr otherwise).
struct CommandLineExit {
  int status = 0;
  std::string message;
};
std::variant<ServerConfig, CommandLineExit> parse_command_line(int argc, const char* const* argv);

}  // namespace vw::server
