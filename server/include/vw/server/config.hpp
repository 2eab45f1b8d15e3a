#pragma once
// The server's settings, from the command line (vwserver --help) or set directly by tests.

#include <cstdint>
#include <optional>
#include <string>
#include <variant>
#include <vector>

#include "vw/net/budget.hpp"

namespace vw::server {

struct ServerConfig {
  std::string world_file;         // empty: the built-in scene below
  std::string scene = "default";  // built-in scene without --world: default or large
  std::uint16_t tcp_port = 7777;  // 0: ephemeral (the bound port is logged)
  std::uint16_t udp_port = 7777;  // 0: ephemeral
  bool bind_all = false;          // false: 127.0.0.1 only
  std::string log_level = "info";
  int tick_rate = 60;           // Hz, 30..120
  bool tcp_only = false;        // no UDP socket; snapshots go over TCP for everyone
  int max_clients = 200;        // measured: the default world at 60 Hz on 2 cores (PERFORMANCE.md)
  double stats_interval = 5.0;  // s between stats lines; 0 disables them
  double timeout = 10.0;        // s without traffic before a client is dropped
  double hello_timeout = 5.0;   // s from accept to Hello
  // Who gets in (docs/OPERATIONS.md, "A closed server").
  std::string auth_key_file;   // --auth-key: admit only connect tokens sealed with this key
  bool insecure_open = false;  // --insecure-open: allow --bind-all without --auth-key
  std::vector<std::string> public_addresses;  // "HOST:PORT" tokens may name; default: the bind
  int max_handshakes = 256;                   // connections before an accepted Hello, at once
  int max_handshakes_per_address = 64;        // of those, from one IP address
  int max_connections_per_address = 0;        // connections of any kind from one IP (0: no limit)
  int max_catch_up = 4;  // steps run at most per pump when late; the rest are dropped
  // Persistence (docs/OPERATIONS.md): on when db_path is set. The command line sets it to --db
  // PATH, or default_db_path() unless --no-db; a ServerConfig built in code starts without one.
  std::string db_path;               // SQLite database (WAL) of the world's dynamic state
  double checkpoint_interval = 1.0;  // s between checkpoints, > 0 (--checkpoint-interval)
  bool fresh = false;                // ignore (and overwrite) what the database holds (--fresh)
  // GET /metrics and /healthz on this port, same address (--http-port; 0 there means off).
  // nullopt: no HTTP listener; 0: an ephemeral port (tests; Server::http_port() tells which).
  std::optional<std::uint16_t> http_port;
  std::string http_bind = "127.0.0.1";  // the HTTP listener's address (--http-bind)
  // The web client's files, served on the HTTP listener (--web-root); empty: `web` beside the
  // binary when it is there (static_files.hpp), else no page (the /ws endpoint still answers).
  std::string web_root;
  // Interest management (docs/PROTOCOL.md, "Interest management").
  bool interest = true;             // false: every movable model to every client
  double bandwidth_kbps = 256;      // per-client snapshot budget
  double floor_hz = 1.0;            // every relevant changed entity at least this often
  bool cull_bodies = false;         // bodies out of sight are culled like avatars
  float visibility_margin = 0.75f;  // m
  int threads = 0;  // the tick's worker threads for interest and encoding (0: the machine's cores)
  // Regions (docs/OPERATIONS.md, "Regions"): without --regions, one server serves one world.
  std::string regions_file;                        // --regions FILE: the region map
  std::string region;                              // --region NAME: the region served
  std::string nats_url = "nats://127.0.0.1:4222";  // --nats URL: the bus between regions
  std::string instance;  // --instance NAME: list this whole world in the directory on --nats
  // --standby: wait until a region of the map (--region, or any) lapses, take it over from its
  // database beside the map and serve it (region/standby.hpp). db_path stays empty until then;
  // standby_restore is false with --no-db.
  bool standby = false;
  bool standby_restore = true;
  std::string bind_address() const { return bind_all ? "0.0.0.0" : "127.0.0.1"; }
};

// Either settings to run with, or an exit: status and what to print (help text on stdout for
// status 0, an error naming the flag on stderr otherwise).
struct CommandLineExit {
  int status = 0;
  std::string message;
};
std::variant<ServerConfig, CommandLineExit> parse_command_line(int argc, const char* const* argv);

// Where vwserver keeps its state without --db: beside --world FILE as FILE's stem + ".state.db"
// (worlds/room.json -> worlds/room.state.db); for a built-in scene, "vworld-<scene>.state.db" in
// the working directory; for a region, beside the map: "<map stem>.<region>.state.db".
std::string default_db_path(const ServerConfig& config);

// Every client's budget (the network layer's and the slots'): the defaults, and the timeouts.
inline net::ClientBudget client_budget(const ServerConfig& config) {
  net::ClientBudget b;
  b.hello_timeout = config.hello_timeout;
  b.timeout = config.timeout;
  return b;
}

}  // namespace vw::server
