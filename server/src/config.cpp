#include "vw/server/config.hpp"

#include <filesystem>

#include <CLI/CLI.hpp>

#include "vw/server/region/region_map.hpp"

namespace vw::server {
namespace {

// --regions names the world itself: --world and --scene would contradict it.
Result<void> apply_region_map(ServerConfig& c, bool scene_given) {
  if (c.region.empty() && !c.standby) {
    return fail("--regions needs --region NAME (the region to serve), or --standby");
  }
  if (!c.world_file.empty() || scene_given) {
    return fail(
        "--regions and --world/--scene: the region map names the world; drop --world "
        "and --scene");
  }
  auto map = region::read_region_map(c.regions_file);
  if (!map) return std::unexpected(map.error());
  if (!c.region.empty()) {
    if (auto r = map->find(c.region); !r) return std::unexpected(r.error());
  }
  c.world_file = map->world_file;
  if (!map->scene.empty()) c.scene = map->scene;
  return {};
}

}  // namespace

std::variant<ServerConfig, CommandLineExit> parse_command_line(int argc, const char* const* argv) {
  ServerConfig c;
  CLI::App app{"vwserver: the authoritative VR world server (TCP sessions, UDP snapshots)",
               "vwserver"};
  app.add_option("--world", c.world_file,
                 "World file (JSON, docs/WORLD_FORMAT.md); default: "
                 "the embedded default world")
      ->check(CLI::ExistingFile);
  auto* scene = app.add_option("--scene", c.scene,
                               "Built-in world when no --world is given: default (one room) or "
                               "large (3 x 3 rooms, 5000 bodies)")
                    ->check(CLI::IsMember({"default", "large"}))
                    ->capture_default_str();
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
  app.add_option("--max-clients", c.max_clients,
                 "Sessions at once; more are refused with ServerFull. The default, 200, is the "
                 "most bots the default world held at 60 Hz with no drops on a 2-core machine "
                 "(docs/PERFORMANCE.md, capacity curve)")
      ->check(CLI::Range(1, 4096))
      ->capture_default_str();
  app.add_option("--stats-interval", c.stats_interval, "Seconds between stats lines (0: none)")
      ->check(CLI::Range(0.0, 3600.0))
      ->capture_default_str();
  app.add_option("--timeout", c.timeout, "Seconds without traffic before a client is dropped")
      ->check(CLI::Range(0.5, 3600.0))
      ->capture_default_str();
  // Who gets in.
  app.add_option("--auth-key", c.auth_key_file,
                 "Key file shared with the application's backend (vwtoken --new-key FILE): only "
                 "clients with a valid, unexpired connect token for this server get in, each "
                 "token once; default: an open server")
      ->check(CLI::ExistingFile);
  app.add_flag("--insecure-open", c.insecure_open,
               "Allow --bind-all without --auth-key (anyone who reaches the port gets in)");
  app.add_option("--public-address", c.public_addresses,
                 "HOST:PORT that connect tokens for this server name (repeatable); default: "
                 "the bind address and TCP port (and localhost:PORT on loopback)");
  app.add_option("--max-handshakes", c.max_handshakes,
                 "Connections waiting for their Hello to be accepted, at once (separate from "
                 "--max-clients)")
      ->check(CLI::Range(1, 65536))
      ->capture_default_str();
  app.add_option("--max-handshakes-per-address", c.max_handshakes_per_address,
                 "Of those, from one IP address")
      ->check(CLI::Range(1, 65536))
      ->capture_default_str();
  app.add_option("--max-connections-per-address", c.max_connections_per_address,
                 "Connections of any kind from one IP address (0: no limit; a NAT may hide many "
                 "users behind one)")
      ->check(CLI::Range(0, 65536))
      ->capture_default_str();
  // Interest management.
  app.add_flag("!--no-interest", c.interest,
               "Send every movable model to every client (no budget, no culling)");
  app.add_option("--bandwidth-kbps", c.bandwidth_kbps, "Per-client snapshot budget, kbit/s")
      ->check(CLI::Range(16.0, 1.0e6))
      ->capture_default_str();
  app.add_option("--floor-hz", c.floor_hz,
                 "Every relevant moving body is refreshed at least this often (0: no floor)")
      ->check(CLI::Range(0.0, 120.0))
      ->capture_default_str();
  app.add_flag("--cull-bodies", c.cull_bodies,
               "Also cull bodies no ray from the client's eye reaches (avatars always are)");
  app.add_option("--visibility-margin", c.visibility_margin,
                 "Metres added to a model's bounds for visibility, so it is sent before it "
                 "comes into view")
      ->check(CLI::Range(0.0, 10.0))
      ->capture_default_str();
  app.add_option("--threads", c.threads,
                 "Threads for each tick's per-client interest and snapshot encoding, the tick's "
                 "own included (0: one per core this process may run on, as taskset or a cpuset "
                 "allows). Snapshots are the same "
                 "whatever the count; more threads only finish the tick sooner")
      ->check(CLI::Range(0, 256))
      ->capture_default_str();
  // Metrics and health (docs/OPERATIONS.md).
  std::uint16_t http_port = 0;
  auto* http = app.add_option("--http-port", http_port,
                              "HTTP port for GET /metrics (Prometheus) and GET /healthz (0: off)")
                   ->capture_default_str();
  app.add_option("--http-bind", c.http_bind,
                 "Address of the HTTP listener (0.0.0.0 for every interface; --bind-all does "
                 "not move it)")
      ->capture_default_str()
      ->needs(http);
  app.add_option("--web-root", c.web_root,
                 "Directory of the web client (index.html and its bundle), served on the HTTP "
                 "port with its WebSocket at /ws; default: `web` beside the vwserver binary")
      ->check(CLI::ExistingDirectory)
      ->needs(http);
  // Persistence.
  bool no_db = false;
  auto* db = app.add_option("--db", c.db_path,
                            "SQLite database (WAL) for the world's dynamic state: restored on "
                            "start, checkpointed while running and on SIGTERM/SIGINT; default: "
                            "beside --world FILE (room.json: room.state.db), or "
                            "vworld-SCENE.state.db in the working directory");
  auto* no_db_flag = app.add_flag("--no-db", no_db, "No persistence: the world starts afresh");
  auto* interval = app.add_option("--checkpoint-interval", c.checkpoint_interval,
                                  "Seconds between checkpoints to the database (> 0)")
                       ->check(CLI::PositiveNumber)
                       ->capture_default_str();
  auto* fresh = app.add_flag("--fresh", c.fresh,
                             "Start from the world, ignoring and overwriting the database");
  no_db_flag->excludes(db)->excludes(fresh)->excludes(interval);
  // Regions.
  auto* regions = app.add_option("--regions", c.regions_file,
                                 "Region map (JSON: the world and named boxes, docs/OPERATIONS.md "
                                 "\"Regions\"): serve one region of it; needs --region")
                      ->check(CLI::ExistingFile);
  app.add_option("--region", c.region, "The region of --regions this server owns")->needs(regions);
  auto* nats = app.add_option("--nats", c.nats_url,
                              "NATS server the regions talk through (and whose directory lists "
                              "--instance)")
                   ->capture_default_str();
  auto* instance = app.add_option("--instance", c.instance,
                                  "List this whole world (no --regions) in the directory on "
                                  "--nats under NAME, so clients find it by name (GET /directory)")
                       ->excludes(regions);
  auto* standby = app.add_flag("--standby", c.standby,
                               "Wait until a region of --regions (--region, or any) stops "
                               "heartbeating, then take it over from its database beside the map")
                      ->needs(regions);
  standby->excludes(db)->excludes(fresh);
  try {
    app.parse(argc, argv);
    if (nats->count() > 0 && regions->count() == 0 && instance->count() == 0) {
      throw CLI::ValidationError("--nats", "needs --regions FILE or --instance NAME");
    }
    if (!c.instance.empty() &&
        (c.instance.find_first_not_of("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ"
                                      "0123456789_-") != std::string::npos)) {
      throw CLI::ValidationError("--instance", "NAME may hold only letters, digits, _ and -");
    }
  } catch (const CLI::CallForHelp&) {
    return CommandLineExit{0, app.help()};
  } catch (const CLI::ParseError& e) {
    return CommandLineExit{2,
                           std::string("vwserver: ") + e.what() + "\nRun with --help for usage."};
  }
  if (http_port != 0) c.http_port = http_port;
  if (c.bind_all && c.auth_key_file.empty() && !c.insecure_open) {
    return CommandLineExit{2,
                           "vwserver: --bind-all without --auth-key would let anyone who reaches "
                           "the port in: give --auth-key FILE (vwtoken --new-key FILE makes one), "
                           "or --insecure-open to run open on purpose\nRun with --help for usage."};
  }
  if (!c.regions_file.empty()) {
    if (auto r = apply_region_map(c, scene->count() > 0); !r) {
      return CommandLineExit{2, "vwserver: " + r.error().message + "\nRun with --help for usage."};
    }
  }
  if (c.standby && c.tcp_port == 0) {
    return CommandLineExit{2,
                           "vwserver: --standby needs --tcp-port PORT (not 0): the directory tells "
                           "clients where the region is served\nRun with --help for usage."};
  }
  c.standby_restore = !no_db;
  if (!no_db && c.db_path.empty() && !c.standby) c.db_path = default_db_path(c);
  if (scene->count() > 0 && !c.world_file.empty()) {
    return CommandLineExit{2,
                           "vwserver: --world and --scene: give one of them (a world file or a "
                           "built-in scene)\nRun with --help for usage."};
  }
  return c;
}

std::string default_db_path(const ServerConfig& config) {
  if (!config.regions_file.empty()) {
    std::filesystem::path p(config.regions_file);
    p.replace_extension("." + config.region + ".state.db");
    return p.string();
  }
  if (config.world_file.empty()) return "vworld-" + config.scene + ".state.db";
  std::filesystem::path p(config.world_file);
  p.replace_extension(".state.db");
  return p.string();
}

}  // namespace vw::server
