#include "vw/server/server.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <csignal>
#include <vector>

#include <spdlog/spdlog.h>

#include "vw/server/network.hpp"
#include "vw/server/persistence.hpp"
#include "vw/server/region/node.hpp"
#include "vw/server/static_files.hpp"
#include "vw/world/world_file.hpp"

namespace vw::server {

namespace {

using Clock = std::chrono::steady_clock;

double clock_seconds() {
  return std::chrono::duration<double>(Clock::now().time_since_epoch()).count();
}

double percentile(std::vector<double>& v, double p) {
  if (v.empty()) return 0;
  const auto k = static_cast<std::size_t>(p * static_cast<double>(v.size() - 1) + 0.5);
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(k), v.end());
  return v[k];
}

}  // namespace

struct Server::Impl {
  ServerConfig config;
  ServerOptions options;
  std::unique_ptr<World> world;
  // Declared before the core, so that it outlives the core's use of it.
  std::unique_ptr<WorkerPool> workers;
  Inbox inbox;
  std::unique_ptr<Network> net;
  std::unique_ptr<ServerCore> core;
  std::thread thread;
  mutable std::mutex stats_mutex;
  ServerStats stats;
  std::atomic<bool> ran{false};
  // Persistence (--db): the writer, and the tick thread's buffer for the next checkpoint.
  std::unique_ptr<Checkpointer> checkpointer;
  WorldState checkpoint_state;
  std::atomic<bool> serving{false};               // the tick loop runs: GET /healthz answers 200
  std::unique_ptr<region::RegionNode> region;     // --regions: this server's part of the map
  std::unique_ptr<region::WorldListing> listing;  // --instance: this world in the directory

  void run();
  void publish(const ServerStats& s) {
    std::lock_guard lock(stats_mutex);
    stats = s;
  }
};

Server::Server(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}

Server::~Server() {
  stop();
}

Result<std::unique_ptr<Server>> Server::create(const ServerConfig& config,
                                               std::unique_ptr<World> world,
                                               scenes::SceneInfo scene,
                                               const ServerOptions& options) {
  if (!world) return fail("Server::create: no world");
  if (config.tick_rate < 1 || config.max_clients < 1 || config.max_catch_up < 1) {
    return fail("Server::create: tick_rate, max_clients and max_catch_up must be at least 1");
  }
  auto impl = std::make_unique<Impl>();
  impl->config = config;
  impl->options = options;
  impl->world = std::move(world);
  // ---- Persistence (--db): restore before the network opens, then open the writer. ----
  if (!config.db_path.empty()) {
    if (!config.fresh) {
      auto stored = read_state(config.db_path);
      if (!stored) return std::unexpected(stored.error());
      if (*stored) {
        const StoredState& st = **stored;
        const std::string here = config.world_file.empty() ? config.scene : config.world_file;
        if (st.world != here) {
          spdlog::warn(
              "persistence: '{}' was written for world '{}', this is '{}'; matching by "
              "model name",
              config.db_path, st.world, here);
        }
        const RestoreReport r = apply_state(*impl->world, st.state);
        spdlog::info(
            "persistence: restored {} of {} saved models from '{}' (tick {}){}", r.restored,
            st.state.bodies.size() + st.bad_rows.size(), config.db_path, st.state.tick,
            st.bad_rows.empty() ? std::string()
                                : ", " + std::to_string(st.bad_rows.size()) + " bad rows skipped");
      } else {
        spdlog::info("persistence: '{}' holds no state yet; starting from the world",
                     config.db_path);
      }
    } else {
      spdlog::info("persistence: --fresh: starting from the world, overwriting '{}'",
                   config.db_path);
    }
    auto cp = Checkpointer::open(
        config.db_path, config.world_file.empty() ? config.scene : config.world_file, config.fresh);
    if (!cp) return std::unexpected(cp.error());
    impl->checkpointer = std::move(*cp);
  }
  // ---- end persistence ----
  Impl* raw = impl.get();
  auto net = Network::open(config, impl->inbox, options.handle_signals, [raw](int signo) {
    spdlog::info("signal {} ({}): shutting down", signo, signo == SIGTERM ? "SIGTERM" : "SIGINT");
    raw->inbox.request_stop();
  });
  if (!net) return std::unexpected(net.error());
  impl->net = std::move(*net);
  // GET /metrics and /healthz, answered on the io thread from the last published stats.
  http::Handlers http_handlers;
  http_handlers.metrics = [raw] {
    ServerStats copy;
    {
      std::lock_guard lock(raw->stats_mutex);
      copy = raw->stats;
    }
    return render_metrics(copy);
  };
  http_handlers.healthy = [raw] { return raw->serving.load(); };
  if (!config.regions_file.empty() || !config.instance.empty()) {
    http_handlers.directory = [raw] {
      std::lock_guard lock(raw->stats_mutex);
      return raw->stats.directory_json;
    };
  }
  if (config.http_port) {
    const std::filesystem::path root =
        config.web_root.empty() ? default_web_root() : std::filesystem::path(config.web_root);
    if (!root.empty()) {
      auto files = StaticFiles::load(root);
      if (!files) return std::unexpected(files.error());
      spdlog::info("vwserver: the web client from {} ({} files)", root.string(), files->size());
      auto shared = std::make_shared<const StaticFiles>(std::move(*files));
      http_handlers.file = [shared](std::string_view path) { return shared->find(path); };
    }
  }
  impl->net->set_http_handlers(std::move(http_handlers));
  CoreOptions co;
  co.config = config;
  co.udp_port = impl->net->udp_port();
  co.clock = &clock_seconds;
  impl->workers = std::make_unique<WorkerPool>(
      config.threads > 0 ? static_cast<std::size_t>(config.threads) : default_threads());
  co.workers = impl->workers.get();
  impl->world->set_jobs(impl->workers.get());  // the step's parallel phases too
  spdlog::info("vwserver: {} thread(s) for the step and per-client interest and encoding",
               impl->workers->threads());
  co.wall_clock = [] {
    return static_cast<std::uint64_t>(std::chrono::duration_cast<std::chrono::seconds>(
                                          std::chrono::system_clock::now().time_since_epoch())
                                          .count());
  };
  if (!config.auth_key_file.empty()) {
    auto key = net::AuthKey::load(config.auth_key_file);
    if (!key) return std::unexpected(key.error());
    co.auth_key = *key;
  }
  co.server_names = config.public_addresses;
  if (co.server_names.empty()) {
    const std::string port = std::to_string(impl->net->tcp_port());
    co.server_names.push_back(config.bind_address() + ":" + port);
    if (!config.bind_all) co.server_names.push_back("localhost:" + port);
  }
  if (co.auth_key) {
    std::string names;
    for (const std::string& n : co.server_names) names += (names.empty() ? "" : ", ") + n;
    spdlog::info("closed server: connect tokens for {} sealed with the key in '{}'", names,
                 config.auth_key_file);
  } else {
    spdlog::warn(
        "open server: anyone who reaches {}:{} gets in (give --auth-key FILE to admit "
        "only connect tokens)",
        config.bind_address(), impl->net->tcp_port());
  }
  auto core = ServerCore::create(*impl->world, std::move(scene), co, impl->net->transport());
  if (!core) return std::unexpected(core.error());
  if (!config.regions_file.empty()) {
    region::RegionNodeConfig rc;
    rc.map_file = config.regions_file;
    rc.region = config.region;
    rc.nats_url = config.nats_url;
    rc.address = co.server_names.front();
    if (impl->net->http_port() != 0) {
      // The same host as the TCP address clients are given, the HTTP listener's port: where a
      // redirected page opens its WebSocket (docs/OPERATIONS.md, "Regions").
      rc.web_address = rc.address.substr(0, rc.address.rfind(':')) + ":" +
                       std::to_string(impl->net->http_port());
    }
    rc.auth_key = co.auth_key;
    auto node = region::RegionNode::create(rc, *impl->world);
    if (!node) return fail("region " + config.region + ": " + node.error().message);
    impl->region = std::move(*node);
  } else if (!config.instance.empty()) {
    auto listing =
        region::WorldListing::create(config.nats_url, config.instance, co.server_names.front());
    if (!listing) return std::unexpected(listing.error());
    impl->listing = std::move(*listing);
  }
  impl->core = std::move(*core);
  impl->net->set_reliable_queue_bound(impl->core->reliable_queue_bound());
  spdlog::info("a connection may queue at most {} KiB (catalogue, meshes in flight and 1 MiB)",
               impl->core->reliable_queue_bound() >> 10);
  return std::unique_ptr<Server>(new Server(std::move(impl)));
}

std::uint16_t Server::tcp_port() const {
  return impl_->net->tcp_port();
}
std::uint16_t Server::udp_port() const {
  return impl_->net->udp_port();
}
std::uint16_t Server::http_port() const {
  return impl_->net->http_port();
}

void Server::run() {
  if (impl_->ran.exchange(true)) return;
  impl_->run();
}

void Server::start() {
  impl_->thread = std::thread([this] { run(); });
}

void Server::stop() {
  impl_->inbox.request_stop();
  if (impl_->thread.joinable()) impl_->thread.join();
}

ServerStats Server::stats() const {
  std::lock_guard lock(impl_->stats_mutex);
  return impl_->stats;
}

// The fixed-tick pump: sleep until the next tick is due, take the events that arrived, run the
// steps that are due (at most max_catch_up; the rest are counted as dropped), hand the sends to
// the network. A pump that starts a period or more late is counted and logged.
void Server::Impl::run() {
  net->start();
  spdlog::info("vwserver: {} models, {} Hz, TCP {}:{}{}", world->model_count(), config.tick_rate,
               config.bind_address(), net->tcp_port(),
               config.tcp_only
                   ? std::string(", TCP only")
                   : ", UDP " + config.bind_address() + ":" + std::to_string(net->udp_port()));
  if (net->http_port() != 0) {
    spdlog::info(
        "vwserver: metrics and health on HTTP {}:{} (GET /metrics, GET /healthz; "
        "the web client's WebSocket at /ws)",
        config.http_bind, net->http_port());
  }
  const double period_seconds = 1.0 / config.tick_rate;
  TimeDilation dilation;
  const auto t0 = Clock::now();
  auto next = t0;
  auto stats_due = t0 + std::chrono::duration_cast<Clock::duration>(
                            std::chrono::duration<double>(config.stats_interval));
  auto late_log_due = t0;
  std::uint64_t late_since_log = 0, dropped_since_log = 0;
  std::vector<NetEvent> events;
  std::vector<double> pump_ms;
  ServerStats s;
  std::uint64_t last_in = 0, last_out = 0;
  auto last_stats = t0;
  // Persistence: the next checkpoint (captured on this thread, written by the Checkpointer).
  const auto checkpoint_every =
      std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(
          config.checkpoint_interval > 0 ? config.checkpoint_interval : 1.0));
  auto checkpoint_due = t0 + checkpoint_every;

  serving = true;
  while (!inbox.wait_until(next)) {
    const auto wake = Clock::now();
    const auto behind = wake - next;
    // Under time dilation the schedule is the dilated one, and one step per pump: catching up
    // would only add to the load.
    const double factor = dilation.factor();
    const double dilated = dilation.dilated_period(period_seconds);
    const auto period =
        std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(dilated));
    const TickPlan plan = plan_tick(std::chrono::duration<double>(behind).count(), dilated,
                                    factor < 1 ? 1 : config.max_catch_up);
    const std::uint64_t due = plan.due, steps = plan.run;
    ++s.pumps;
    if (plan.late()) {
      ++s.late_ticks;
      ++late_since_log;
      s.dropped_steps += plan.dropped;
      dropped_since_log += plan.dropped;
      if (wake >= late_log_due) {
        spdlog::warn(
            "late tick: {:.1f} ms behind; {} late ticks, {} steps dropped since the last "
            "warning",
            std::chrono::duration<double, std::milli>(behind).count(), late_since_log,
            dropped_since_log);
        late_since_log = dropped_since_log = 0;
        late_log_due = wake + std::chrono::seconds(1);
      }
    }
    const double now = std::chrono::duration<double>(wake - t0).count();
    inbox.drain(events);
    const double t0_seconds = std::chrono::duration<double>(t0.time_since_epoch()).count();
    for (NetEvent& e : events) {
      if (e.received_at >= 0) e.received_at -= t0_seconds;  // onto the pump's clock
      core->handle(std::move(e), now);
    }
    // Replies to what arrived (Pongs above all: their hold is measured to here) go out now,
    // not after the step.
    net->flush();
    const auto handled = Clock::now();
    if (region) region->before_steps(*world, now);
    core->set_time_dilation(factor);
    for (std::uint64_t i = 0; i < steps; ++i) {
      core->tick(now, i + 1 == steps);
      if (options.extra_tick_seconds > 0) {
        const auto until =
            Clock::now() + std::chrono::duration_cast<Clock::duration>(
                               std::chrono::duration<double>(options.extra_tick_seconds));
        while (Clock::now() < until) {
        }
      }
    }
    if (region) {
      region->after_steps(*world, now);
      region->cross_avatars(*core, now);
      s.region_metrics = region::render_metrics(region->stats());
      s.directory_json = region->directory();
    } else if (listing) {
      listing->beat(static_cast<double>(core->client_count()), now);
      s.directory_json = listing->directory();
    }
    net->flush();
    const auto done = Clock::now();
    next += period * static_cast<Clock::rep>(due);

    dilation.observe(
        std::chrono::duration<double>(done - wake).count() / static_cast<double>(steps),
        period_seconds);
    s.time_dilation = dilation.factor();
    pump_ms.push_back(std::chrono::duration<double, std::milli>(done - wake).count());
    s.clients = core->client_count();
    s.connections = net->connection_count();
    s.steps = core->counters().steps;
    s.core = core->counters();
    s.last_phases = core->phases();
    s.events_ms = std::chrono::duration<double, std::milli>(handled - wake).count();
    s.bytes_in = net->counters().bytes_in.load();
    s.bytes_out = net->counters().bytes_out.load();
    s.datagrams_rejected = s.core.datagrams_unknown_client + net->counters().datagrams_oversize +
                           net->counters().datagrams_dropped_inbox;
    for (std::uint64_t f : s.core.datagram_faults) s.datagrams_rejected += f;
    // Persistence: copy the state (a plain struct) and hand it to the writer; never waits.
    if (checkpointer) {
      if (done >= checkpoint_due) {
        capture_state(*world, checkpoint_state);
        checkpointer->submit(checkpoint_state);
        checkpoint_due += checkpoint_every;
        if (checkpoint_due <= done) checkpoint_due = done + checkpoint_every;
      }
      const CheckpointStats cs = checkpointer->stats();
      s.checkpoints = cs.checkpoints;
      s.checkpoint_failures = cs.failures;
      s.last_checkpoint_ms = cs.last_ms;
    }
    // Metrics (GET /metrics).
    s.tick_seconds.observe(std::chrono::duration<double>(done - wake).count());
    s.interest_seconds_total += s.last_phases.interest / 1000.0;
    s.datagrams_out = net->counters().datagrams_out.load();
    s.datagrams_send_failed = net->counters().datagrams_send_failed.load();
    s.datagrams_oversize = net->counters().datagrams_oversize.load();
    s.datagrams_inbox_full = net->counters().datagrams_dropped_inbox.load();
    s.slow_clients = net->counters().slow_clients.load();
    s.connections_refused = net->counters().refused.load();
    s.http_requests = net->counters().http_requests.load();
    s.http_refused = net->counters().http_refused.load();
    publish(s);

    if (config.stats_interval > 0 && done >= stats_due) {
      const double secs = std::chrono::duration<double>(done - last_stats).count();
      const double p50 = percentile(pump_ms, 0.5), p99 = percentile(pump_ms, 0.99);
      spdlog::info(
          "stats: {} clients, tick p50 {:.2f} ms p99 {:.2f} ms (period {:.1f} ms), {} late, {} "
          "dropped steps, time dilation {:.2f}, in {:.1f} KiB/s, out {:.1f} KiB/s, {} datagrams "
          "rejected, {} corrections",
          s.clients, p50, p99, 1000.0 / config.tick_rate, s.late_ticks, s.dropped_steps,
          s.time_dilation, static_cast<double>(s.bytes_in - last_in) / 1024.0 / secs,
          static_cast<double>(s.bytes_out - last_out) / 1024.0 / secs, s.datagrams_rejected,
          s.core.corrections);
      last_in = s.bytes_in;
      last_out = s.bytes_out;
      last_stats = done;
      pump_ms.clear();
      stats_due = done + std::chrono::duration_cast<Clock::duration>(
                             std::chrono::duration<double>(config.stats_interval));
    }
    if (pump_ms.size() > 100000) pump_ms.clear();  // stats off: keep memory bounded
  }

  serving = false;
  spdlog::info("shutting down: Bye to {} clients", core->client_count());
  core->shutdown("server shutting down");
  net->flush();
  // Persistence: the final checkpoint, synchronously (the clean shutdown path).
  if (checkpointer) {
    capture_state(*world, checkpoint_state);
    const std::size_t n = checkpoint_state.bodies.size();
    if (auto ok = checkpointer->flush(checkpoint_state); ok) {
      spdlog::info("persistence: final checkpoint of {} models written to '{}'", n, config.db_path);
    } else {
      spdlog::error("persistence: the final checkpoint failed: {}", ok.error().message);
    }
    const CheckpointStats cs = checkpointer->stats();
    s.checkpoints = cs.checkpoints;
    s.checkpoint_failures = cs.failures;
    s.last_checkpoint_ms = cs.last_ms;
  }
  net->shutdown(2.0);
  s.clients = 0;
  s.connections = net->connection_count();
  publish(s);
  spdlog::info("stopped after {} steps", core->counters().steps);
}

TickPlan plan_tick(double behind, double period, int max_catch_up) {
  TickPlan p;
  if (behind > 0 && period > 0) p.due = static_cast<std::uint64_t>(behind / period) + 1;
  p.run = std::min<std::uint64_t>(p.due, static_cast<std::uint64_t>(std::max(1, max_catch_up)));
  p.dropped = p.due - p.run;
  return p;
}

Result<LoadedScene> load_world(const ServerConfig& config) {
  if (config.world_file.empty()) {
    auto world = std::make_unique<World>();
    Result<scenes::SceneInfo> scene = fail("--scene: unknown scene '" + config.scene + "'");
    if (config.scene == "default" || config.scene.empty()) {
      scene = scenes::build_default_world(*world);
    } else if (config.scene == "large") {
      scene = scenes::build_large_world(*world);
    } else {
      return std::unexpected(scene.error());
    }
    if (!scene) return fail("the " + config.scene + " world: " + scene.error().message);
    return LoadedScene{std::move(world), std::move(*scene)};
  }
  auto loaded = open_world_file(config.world_file);
  if (!loaded) return std::unexpected(loaded.error());
  return LoadedScene{std::move(loaded->world), std::move(loaded->info)};
}

}  // namespace vw::server
