#include "vw/server/region/node.hpp"

#include <unistd.h>
#include <chrono>
#include <cstdio>

#include <spdlog/spdlog.h>

namespace vw::server::region {
namespace {

std::int64_t wall_ns() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(
             std::chrono::system_clock::now().time_since_epoch())
      .count();
}

BodyState state_of(const ModelInfo& m) {
  return {m.pose, m.linear_velocity, m.angular_velocity, m.sleeping};
}

}  // namespace

struct RegionNode::Impl {
  RegionMap map;
  std::uint32_t self = 0;
  RegionNodeConfig config;
  std::unique_ptr<Bus> bus;
  std::unique_ptr<Directory> directory;
  std::unique_ptr<HandoffEngine> engine;
  std::unique_ptr<HandoffLink> link;
  std::vector<ModelId> ids;            // movable model index -> World id
  std::vector<std::int64_t> index_of;  // World slot -> movable model index, or -1
  std::vector<BodyState> last_seen;    // of models this region does not own
  std::vector<std::uint8_t> ghosted;   // refreshed by a ghost in the last second
  std::vector<double> ghost_at;
  std::vector<std::pair<std::uint32_t, BodyState>> waiting;  // frozen at the border
  std::vector<GhostBatch> ghosts;
  std::uint64_t tick = 0;
  double next_heartbeat = 0;
  double bus_latency = 0;
  double last_now = 0;
  bool fenced = false;

  // A model not ours is put where its owner last said, asleep unless it moves there.
  void hold(World& world, std::uint32_t m, const BodyState& s) {
    (void)world.set_body_state(ids[m], s.pose, s.sleeping ? Vec3(0) : s.linear,
                               s.sleeping ? Vec3(0) : s.angular, s.sleeping);
  }
};

RegionNode::RegionNode(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
RegionNode::~RegionNode() {
  if (auto r = impl_->directory->release(); !r) {
    spdlog::warn("region {}: could not release it in the directory ({}); it lapses in {} s",
                 impl_->config.region, r.error().message, impl_->config.lapse);
  }
}

Result<std::unique_ptr<RegionNode>> RegionNode::create(const RegionNodeConfig& config,
                                                       World& world) {
  auto impl = std::make_unique<Impl>();
  impl->config = config;
  auto map = read_region_map(config.map_file);
  if (!map) return std::unexpected(map.error());
  impl->map = std::move(*map);
  auto self = impl->map.find(config.region);
  if (!self) return std::unexpected(self.error());
  impl->self = static_cast<std::uint32_t>(*self);
  std::vector<std::uint32_t> owners;
  for (ModelId id : world.models()) {
    const auto info = world.info(id);
    if (!info || info->kind != ModelKind::Dynamic) continue;
    impl->ids.push_back(id);
    impl->last_seen.push_back(state_of(*info));
    owners.push_back(static_cast<std::uint32_t>(impl->map.owner_of(info->pose.p)));
  }
  const std::size_t n = impl->ids.size();
  for (std::uint32_t m = 0; m < n; ++m) {
    const std::uint32_t slot = impl->ids[m].slot();
    if (slot >= impl->index_of.size()) impl->index_of.resize(slot + 1, -1);
    impl->index_of[slot] = m;
  }
  impl->ghosted.assign(n, 0);
  impl->ghost_at.assign(n, -1e9);
  BusOptions bo;
  bo.url = config.nats_url;
  bo.name = "vwserver region " + config.region;
  auto bus = Bus::connect(bo);
  if (!bus) return std::unexpected(bus.error());
  impl->bus = std::move(*bus);
  const std::string instance =
      config.region + "@" + config.address + "/" + std::to_string(::getpid());
  impl->directory = std::make_unique<Directory>(*impl->bus, instance, config.lapse);
  if (auto r = impl->directory->open(); !r) return std::unexpected(r.error());
  impl->engine = std::make_unique<HandoffEngine>(impl->map, impl->self, owners);
  if (auto r =
          impl->directory->acquire(config.region, config.address,
                                   static_cast<double>(impl->engine->owned_count()), wall_ns());
      !r) {
    return std::unexpected(r.error());
  }
  impl->link = std::make_unique<HandoffLink>(*impl->bus, impl->map, impl->self);
  if (auto r = impl->link->start(); !r) return std::unexpected(r.error());
  // Other regions' models sleep where they are until their owners' ghosts move them.
  for (std::uint32_t m = 0; m < n; ++m) {
    if (!impl->engine->owns(m)) {
      impl->last_seen[m].sleeping = true;
      impl->hold(world, m, impl->last_seen[m]);
    }
  }
  spdlog::info(
      "region {}: {} of the world's {} movable models are this region's; bus {}, "
      "directory bucket {}",
      config.region, impl->engine->owned_count(), n, config.nats_url, kDirectoryBucket);
  return std::unique_ptr<RegionNode>(new RegionNode(std::move(impl)));
}

void RegionNode::before_steps(World& world, double now) {
  Impl& s = *impl_;
  for (const GhostBatch& g : s.ghosts) {
    for (const auto& [m, state] : g.bodies) {
      if (m >= s.ids.size() || s.engine->owns(m) || !valid_state(state)) continue;
      s.last_seen[m] = state;
      s.ghost_at[m] = now;
      s.hold(world, m, state);
    }
  }
  s.ghosts.clear();
  for (const auto& [m, state] : s.waiting) {
    BodyState still = state;
    still.sleeping = true;
    s.hold(world, m, still);
  }
}

void RegionNode::after_steps(World& world, double now) {
  Impl& s = *impl_;
  ++s.tick;
  s.last_now = now;
  std::vector<IndexedBody> owned;
  for (std::uint32_t m = 0; m < s.ids.size(); ++m) {
    if (s.engine->owns(m)) {
      if (auto info = world.info(s.ids[m])) owned.emplace_back(m, state_of(*info));
    }
  }
  // Models not ours that our step moved (a push, a fall) go back to where their owner has them.
  for (ModelId id : world.moved()) {
    if (id.slot() >= s.index_of.size() || s.index_of[id.slot()] < 0) continue;
    const auto m = static_cast<std::uint32_t>(s.index_of[id.slot()]);
    if (!s.engine->owns(m) && now - s.ghost_at[m] > 0.5) s.hold(world, m, s.last_seen[m]);
  }
  s.engine->tick(now, owned);
  std::vector<IndexedBody> simulated;
  for (const auto& b : owned) {
    if (!s.engine->frozen(b.first)) simulated.push_back(b);
  }
  s.link->publish_ghosts(s.tick, simulated);
  s.link->pump(*s.engine, now, s.ghosts);
  HandoffEvents e = s.engine->take_events();
  for (auto m : e.frozen) {
    for (const auto& b : owned) {
      if (b.first == m) s.waiting.emplace_back(m, b.second);
    }
  }
  auto unwait = [&](std::uint32_t m) {
    std::erase_if(s.waiting, [&](const auto& w) { return w.first == m; });
  };
  for (auto m : e.thawed) {
    for (const auto& w : s.waiting) {
      if (w.first == m) s.hold(world, m, w.second);
    }
    unwait(m);
  }
  for (auto m : e.released) {
    for (const auto& w : s.waiting) {
      if (w.first == m) s.last_seen[m] = w.second;
    }
    unwait(m);
    s.ghost_at[m] = now;  // the new owner's ghosts take it from here
  }
  for (const auto& [m, state] : e.adopted) {
    unwait(m);
    s.hold(world, m, state);
    spdlog::debug("region {}: model {} is ours now", s.config.region, m);
  }
  if (now >= s.next_heartbeat && !s.fenced) {
    s.next_heartbeat = now + s.config.heartbeat;
    const auto t0 = std::chrono::steady_clock::now();
    auto r = s.directory->heartbeat(static_cast<double>(s.engine->owned_count()));
    s.bus_latency = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    if (!r) {
      spdlog::error("region {}: {}", s.config.region, r.error().message);
      s.fenced = r.error().message.find("taken over") != std::string::npos;
    }
  }
}

RegionStats RegionNode::stats() const {
  const Impl& s = *impl_;
  RegionStats out;
  out.region = s.config.region;
  out.owned = s.engine->owned_count();
  out.frozen = s.waiting.size();
  out.handoffs = s.engine->counters();
  out.link = s.link->counters();
  out.bus = s.bus->stats();
  out.bus_latency = s.bus_latency;
  for (std::uint32_t m = 0; m < s.ids.size(); ++m) {
    out.ghosts += !s.engine->owns(m) && s.last_now - s.ghost_at[m] < 0.5;  // fresh proxies
  }
  return out;
}

std::string render_metrics(const RegionStats& r) {
  std::string out;
  const std::string label = "{region=\"" + r.region + "\"} ";
  auto metric = [&](const char* name, const char* type, const char* help, double value) {
    char number[32];
    std::snprintf(number, sizeof number, "%.17g", value);
    out += std::string("# HELP ") + name + " " + help + "\n# TYPE " + name + " " + type + "\n" +
           name + label + number + "\n";
  };
  auto count = [&](const char* name, const char* help, std::uint64_t value) {
    metric(name, "counter", help, static_cast<double>(value));
  };
  metric("vw_region_owned_models", "gauge", "Movable models this region owns (simulates)",
         static_cast<double>(r.owned));
  metric("vw_region_ghosts", "gauge", "Neighbours' border models held here as proxies",
         static_cast<double>(r.ghosts));
  metric("vw_region_waiting_models", "gauge",
         "Bodies offered to a neighbour, waiting at the border", static_cast<double>(r.frozen));
  count("vw_region_handoffs_in_total", "Bodies adopted from neighbours", r.handoffs.in);
  count("vw_region_handoffs_out_total", "Bodies handed to neighbours (Done received)",
        r.handoffs.out);
  count("vw_region_handoffs_failed_total", "Offers unanswered after fail_after (logged)",
        r.handoffs.failed);
  count("vw_region_handoff_refused_total", "Peer handoff messages refused here (logged)",
        r.handoffs.refused);
  count("vw_region_bus_malformed_total", "Bus messages that did not decode (logged)",
        r.link.malformed);
  count("vw_region_bus_bytes_out_total", "Bytes published on the bus", r.bus.bytes_out);
  count("vw_region_bus_bytes_in_total", "Bytes received from the bus", r.bus.bytes_in);
  count("vw_region_bus_dropped_total", "Bus messages dropped: the receive queue was full",
        r.bus.dropped);
  count("vw_region_bus_reconnects_total", "Reconnections to the NATS server", r.bus.reconnects);
  metric("vw_region_bus_connected", "gauge", "1 while connected to the NATS server",
         r.bus.connected ? 1.0 : 0.0);
  metric("vw_region_bus_latency_seconds", "gauge",
         "Round trip of the last directory heartbeat (a JetStream write)", r.bus_latency);
  return out;
}

}  // namespace vw::server::region
