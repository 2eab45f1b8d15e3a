#pragma once
// The server: a World, the tick pump on one thread and the network on another. No Asio here.
//
//   auto server = vw::server::Server::create(config, std::move(world), scene, {});
//   (*server)->run();          // blocks until SIGINT/SIGTERM (or stop() from another thread)
//
// Threads: the io thread (network.cpp) owns every socket; the tick thread owns the World and
// every session. Between them: the Inbox (a mutexed vector the tick swaps out once per tick)
// and the outbox (the tick's sends, handed over once per tick with one post). The tick never
// waits on a socket, and socket handlers never wait on World::step.

#include <atomic>
#include <cstdint>
#include <memory>
#include <mutex>
#include <string>
#include <thread>

#include "vw/geometry/types.hpp"
#include "vw/server/config.hpp"
#include "vw/server/core.hpp"
#include "vw/server/dilation.hpp"
#include "vw/server/metrics.hpp"
#include "vw/world/scenes.hpp"
#include "vw/world/world.hpp"

namespace vw::server {

// A copy of the server's figures, safe to take from any thread.
struct ServerStats {
  std::size_t clients = 0;
  std::size_t connections = 0;
  std::uint64_t pumps = 0;          // wake-ups of the tick loop
  std::uint64_t steps = 0;          // World::step calls
  std::uint64_t late_ticks = 0;     // pumps that started a period or more behind schedule
  std::uint64_t dropped_steps = 0;  // steps not run to catch up (over max_catch_up)
  std::uint64_t bytes_in = 0, bytes_out = 0;
  std::uint64_t datagrams_rejected = 0;  // failed open(): spoofed, replayed, corrupt, unknown
  CoreCounters core;
  TickPhases last_phases;
  double events_ms = 0;  // handling the last pump's events
  // Persistence (zero when the server runs without a database).
  std::uint64_t checkpoints = 0, checkpoint_failures = 0;
  double last_checkpoint_ms = 0;  // writing the last checkpoint (off the tick thread)
  // Metrics (GET /metrics, metrics.hpp).
  TickHistogram tick_seconds;         // the time of every pump
  double interest_seconds_total = 0;  // TickPhases::interest, summed over pumps
  std::uint64_t datagrams_out = 0, datagrams_send_failed = 0;
  std::uint64_t datagrams_oversize = 0, datagrams_inbox_full = 0;
  std::uint64_t slow_clients = 0, http_requests = 0, http_refused = 0;
  std::uint64_t connections_refused = 0;  // at accept: over the handshake pool or its address
  std::string region_metrics;  // --regions: the region's /metrics lines (region/node.hpp)
  std::string directory_json;  // --regions or --instance: GET /directory (region/directory.hpp)
  double time_dilation = 1;    // world seconds per wall second (dilation.hpp)
};

struct ServerOptions {
  bool handle_signals = true;  // SIGINT/SIGTERM -> Bye to every client, exit
  // Overload tests: this many seconds of busy work added to every tick.
  double extra_tick_seconds = 0;
};

class Server {
 public:
  // Binds the sockets (errors name the address and port) and prepares the world.
  static Result<std::unique_ptr<Server>> create(const ServerConfig& config,
                                                std::unique_ptr<World> world,
                                                scenes::SceneInfo scene,
                                                const ServerOptions& options = {});
  ~Server();  // stop()s
  Server(const Server&) = delete;
  Server& operator=(const Server&) = delete;

  std::uint16_t tcp_port() const;
  std::uint16_t udp_port() const;   // 0 when TCP-only
  std::uint16_t http_port() const;  // 0 when there is no HTTP listener (no --http-port)

  // Runs the tick loop on this thread until a signal or stop(); then Bye to everyone.
  void run();
  // run() on a thread of its own (tests).
  void start();
  // Asks run() to finish (any thread) and, when start() made the thread, joins it.
  void stop();
  ServerStats stats() const;

  struct Impl;

 private:
  explicit Server(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

// How many steps one wake-up of the pump runs, `behind` seconds after the tick was due: every
// period that has passed is due; at most max_catch_up run, the rest are dropped (counted).
struct TickPlan {
  std::uint64_t due = 1, run = 1, dropped = 0;
  bool late() const { return due > 1; }
};
TickPlan plan_tick(double behind, double period, int max_catch_up);

// The world the command line asks for: --world FILE, else the embedded default world.
struct LoadedScene {
  std::unique_ptr<World> world;
  scenes::SceneInfo scene;
};
Result<LoadedScene> load_world(const ServerConfig& config);

}  // namespace vw::server
