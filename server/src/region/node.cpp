#include "vw/server/region/node.hpp"

#include <unistd.h>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <map>

#include <spdlog/spdlog.h>

#include "vw/server/core.hpp"
#include "vw/server/region/standby.hpp"

namespace vw::server::region {
namespace {

constexpr double kOwnersTimeout = 2.0;  // s a starting region waits for the live ones' answers
constexpr double kFreshGhost = 0.25;  // s since the last ghost within which a proxy tracks its body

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
  std::string directory_json;  // GET /directory, refreshed with each heartbeat
  // Avatar crossings in flight: by client id, the request re-sent until its ticket comes.
  struct Crossing {
    AvatarRequest request;
    double sent_at = 0;
    double started_at = 0;
    bool warned = false;  // logged as unanswered
  };
  std::map<std::uint64_t, Crossing> crossings;
  // Tickets issued to neighbours' requests, by request id: a repeated request gets the same
  // ticket again (its arrival poses refreshed), not a second one that would expire unused.
  struct Issued {
    AvatarTicket ticket;
    std::string arrival;  // the key ServerCore::expect_arrival knows it by
    double expires_at = 0;
  };
  std::map<std::uint64_t, Issued> issued;
  std::vector<AvatarMessage> avatar_inbox;
  std::uint64_t crossing_sequence = 0;
  std::uint64_t avatars_redirected = 0, tickets_issued = 0, crossings_refused = 0;
  std::uint64_t crossings_unanswered = 0;

  void answer(ServerCore& core, const AvatarRequest& r, double now);
  void redirect(ServerCore& core, const AvatarTicket& t);

  // A model not ours is put where its owner last said, asleep unless it moves there.
  void hold(World& world, std::uint32_t m, const BodyState& s) {
    (void)world.set_body_state(ids[m], s.pose, s.sleeping ? Vec3(0) : s.linear,
                               s.sleeping ? Vec3(0) : s.angular, s.sleeping);
  }
};

namespace {

// Our world (a checkpoint, or the world file) may predate handoffs that happened while this
// region was down: the live regions say which models they own now (those are theirs, though
// the checkpoint has them here) and which they handed here (those are ours, though the
// checkpoint has them elsewhere). A region that does not answer keeps what the world says.
Result<void> reconcile(RegionNode::Impl& s, std::vector<std::uint32_t>& owners) {
  auto entries = s.directory->list(wall_ns());
  if (!entries) return std::unexpected(entries.error());
  std::vector<std::uint32_t> live;
  std::string asked;
  for (const DirectoryEntry& e : *entries) {
    auto r = s.map.find(e.record.region);
    if (!r || *r == s.self || e.lapsed) continue;
    live.push_back(static_cast<std::uint32_t>(*r));
    asked += (asked.empty() ? "" : ", ") + e.record.region;
  }
  if (live.empty()) return {};
  auto answers = owners_now(*s.bus, s.map, s.self, live, kOwnersTimeout);
  if (!answers) return std::unexpected(answers.error());
  std::size_t theirs = 0, handed_here = 0;
  std::vector<std::uint8_t> claimed(owners.size(), 0);
  for (const OwnersAnswer& a : *answers) {
    for (std::uint32_t m : a.owned) {
      if (m >= owners.size()) continue;
      theirs += owners[m] == s.self;
      owners[m] = a.from;
      claimed[m] = 1;
    }
  }
  for (const OwnersAnswer& a : *answers) {
    for (std::uint32_t m : a.believed_yours) {
      if (m >= owners.size() || claimed[m] || owners[m] == s.self) continue;
      owners[m] = s.self;
      ++handed_here;
    }
  }
  std::string silent;
  for (std::uint32_t r : live) {
    if (std::none_of(answers->begin(), answers->end(),
                     [&](const auto& a) { return a.from == r; })) {
      silent += (silent.empty() ? "" : ", ") + s.map.regions[r].name;
    }
  }
  spdlog::info(
      "region {}: owners reconciled with regions {}: {} models of this world are theirs now, {} "
      "were handed here since it was saved{}",
      s.config.region, asked, theirs, handed_here,
      silent.empty() ? "" : "; no answer from " + silent + " (its models as this world has them)");
  return {};
}

}  // namespace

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
  const std::string instance = instance_id(config.region, config.address);
  impl->directory = std::make_unique<Directory>(*impl->bus, instance, config.lapse);
  impl->directory->set_web_address(config.web_address);
  if (auto r = impl->directory->open(); !r) return std::unexpected(r.error());
  const auto checkpointed =
      static_cast<double>(std::count(owners.begin(), owners.end(), impl->self));
  if (auto r = impl->directory->acquire(config.region, config.address, checkpointed, wall_ns());
      !r) {
    return std::unexpected(r.error());
  }
  impl->link = std::make_unique<HandoffLink>(*impl->bus, impl->map, impl->self);
  if (auto r = impl->link->start(); !r) return std::unexpected(r.error());
  if (auto r = reconcile(*impl, owners); !r) return std::unexpected(r.error());
  impl->engine = std::make_unique<HandoffEngine>(impl->map, impl->self, owners);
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
      config.region, impl->engine->owned_count(), n, redacted_url(config.nats_url),
      kDirectoryBucket);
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
    // A sleeping ghost is not re-sent every tick: it stays where its owner said it sleeps.
    if (!s.engine->owns(m) && (now - s.ghost_at[m] > 0.5 || s.last_seen[m].sleeping)) {
      s.hold(world, m, s.last_seen[m]);
    }
  }
  s.engine->tick(now, owned);
  // Offered bodies too: the neighbour's proxy follows them up to the Release (a frozen one as
  // held still), so that the neighbour goes on from there when it adopts it.
  s.link->publish_ghosts(s.tick, owned, now);
  s.link->pump(*s.engine, now, s.ghosts, &s.avatar_inbox);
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
    // Simulated here on (not held back) until the new owner's ghosts take it from here.
    for (const auto& b : owned) {
      if (b.first == m) s.last_seen[m] = b.second;
    }
    unwait(m);
    s.ghost_at[m] = now;
  }
  for (const auto& [m, state] : e.adopted) {
    unwait(m);
    // A proxy that followed the old owner's ghosts up to its Release has gone on from the last
    // one in our own step: that is where the body is now (the Release's state is a bus trip
    // old). One whose ghosts stopped, or that its owner held still (a ghost asleep: the Release
    // has its velocities), starts from the Release's state.
    if (now - s.ghost_at[m] > kFreshGhost || s.last_seen[m].sleeping) s.hold(world, m, state);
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
    if (auto j = directory_json(*s.bus, s.config.lapse, wall_ns(), s.config.region)) {
      s.directory_json = std::move(*j);
    }
  }
}

namespace {

bool valid_pose(const Pose& p) {
  return valid_state(BodyState{p, Vec3(0.0f), Vec3(0.0f), false});
}

std::string random_ticket() {
  const auto key = net::SessionKey::random();  // 128 of its random bits
  std::string out(net::kArrivalTicketPrefix);
  for (std::size_t i = 0; i < 16; ++i) {
    const std::uint8_t b = key.bytes[i];
    constexpr char kHex[] = "0123456789abcdef";
    out += kHex[b >> 4];
    out += kHex[b & 15];
  }
  return out;
}

}  // namespace

// A neighbour's client is walking in: a one-time ticket for this server, and its avatar's poses
// kept for the Hello that brings it.
void RegionNode::Impl::answer(ServerCore& core, const AvatarRequest& r, double now) {
  std::erase_if(issued, [&](const auto& i) { return i.second.expires_at < now; });
  const bool poses_ok = valid_pose(r.head) && valid_pose(r.left) && valid_pose(r.right);
  if (auto again = issued.find(r.id); again != issued.end() && poses_ok &&
                                      again->second.ticket.client_id == r.client_id &&
                                      again->second.ticket.to == r.from) {
    core.expect_arrival(again->second.arrival, {r.head, r.left, r.right}, again->second.expires_at,
                        r.client_id);
    link->send_avatar(again->second.ticket);
    return;
  }
  AvatarTicket t{r.id, self, r.from, r.client_id, config.address, {}, {}, config.web_address};
  std::string arrival;
  if (!poses_ok || map.owner_of(r.head.p) != self) {
    t.refused = poses_ok ? "the head is not in region " + config.region
                         : "the avatar's poses are not finite unit poses";
  } else if (config.auth_key) {
    const auto wall = static_cast<std::uint64_t>(wall_ns() / 1'000'000'000);
    auto token =
        net::mint_token(*config.auth_key, r.user.empty() ? "client" : r.user, config.address, wall,
                        static_cast<std::uint64_t>(std::ceil(config.ticket_ttl)), r.client_id);
    if (token) {
      t.token = net::encode_token(*token);
      arrival = net::private_text(*token);
    } else {
      t.refused = "cannot mint a token: " + token.error().message;
    }
  } else {
    t.token = random_ticket();
    arrival = t.token;
  }
  if (t.refused.empty()) {
    core.expect_arrival(arrival, {r.head, r.left, r.right}, now + config.ticket_ttl, r.client_id);
    issued[r.id] = {t, arrival, now + config.ticket_ttl};
    ++tickets_issued;
  } else {
    ++crossings_refused;
    spdlog::warn("region {}: refused the avatar of client {} from region {}: {}", config.region,
                 r.client_id, map.regions[r.from].name, t.refused);
  }
  link->send_avatar(t);
}

void RegionNode::Impl::redirect(ServerCore& core, const AvatarTicket& t) {
  const auto it = crossings.find(t.client_id);
  if (it == crossings.end() || it->second.request.id != t.id) return;  // a repeat, or stale
  crossings.erase(it);
  if (!t.refused.empty()) {
    ++crossings_refused;
    spdlog::warn("region {}: region {} refused client {}'s avatar: {}", config.region,
                 map.regions[t.from].name, t.client_id, t.refused);
    return;
  }
  if (core.redirect(t.client_id, t.address, t.token,
                    "crossed into region " + map.regions[t.from].name, config.redirect_grace,
                    t.web_address)) {
    ++avatars_redirected;
  }
}

void RegionNode::cross_avatars(ServerCore& core, double now) {
  Impl& s = *impl_;
  for (const AvatarMessage& m : s.avatar_inbox) {
    if (const auto* r = std::get_if<AvatarRequest>(&m)) s.answer(core, *r, now);
    if (const auto* t = std::get_if<AvatarTicket>(&m)) s.redirect(core, *t);
  }
  s.avatar_inbox.clear();
  constexpr double kResend = 0.5;      // s between requests while the neighbour does not answer
  constexpr double kUnanswered = 2.0;  // s before that is logged as a failed crossing
  std::map<std::uint64_t, Impl::Crossing> still;
  for (const ServerCore::ClientAvatar& a : core.avatars()) {
    if (a.redirected) continue;
    const auto to = static_cast<std::uint32_t>(s.map.owner_of(a.poses.head.p));
    if (to == s.self || s.map.regions[s.self].distance(a.poses.head.p) < s.config.crossing_depth) {
      continue;  // home, or not far enough across to be handed over (no back and forth)
    }
    auto it = s.crossings.find(a.client_id);
    Impl::Crossing c;
    if (it != s.crossings.end() && it->second.request.to == to) {
      c = it->second;
    } else {
      c.request.id = (std::uint64_t{s.self} + 1) << 48 | ++s.crossing_sequence;
      c.request.from = s.self;
      c.request.to = to;
      c.request.client_id = a.client_id;
      c.request.user = a.name;
      c.sent_at = -1e9;
      c.started_at = now;
    }
    c.request.head = a.poses.head;
    c.request.left = a.poses.left;
    c.request.right = a.poses.right;
    if (now - c.sent_at >= kResend) {
      c.sent_at = now;
      s.link->send_avatar(c.request);
    }
    if (!c.warned && now - c.started_at >= kUnanswered) {
      c.warned = true;
      ++s.crossings_unanswered;
      spdlog::warn(
          "region {}: crossing failed: region {} has not answered for {:.0f} s the crossing of "
          "client {} (head at x {:.2f}, z {:.2f}); asked again every {} s",
          s.config.region, s.map.regions[to].name, kUnanswered, a.client_id, a.poses.head.p.x,
          a.poses.head.p.z, kResend);
    }
    still.emplace(a.client_id, std::move(c));
  }
  s.crossings = std::move(still);
}

const std::string& RegionNode::directory() const {
  return impl_->directory_json;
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
  out.avatars_redirected = s.avatars_redirected;
  out.tickets_issued = s.tickets_issued;
  out.crossings_refused = s.crossings_refused;
  out.crossings_unanswered = s.crossings_unanswered;
  for (std::uint32_t m = 0; m < s.ids.size(); ++m) {
    // Fresh proxies: a sleeping one is refreshed every kSleepingGhostRefresh s.
    out.ghosts += !s.engine->owns(m) && s.last_now - s.ghost_at[m] < kSleepingGhostRefresh + 0.5;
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
  count("vw_region_avatars_redirected_total",
        "Clients redirected to a neighbour their avatar crossed into", r.avatars_redirected);
  count("vw_region_avatar_tickets_total", "Arrival tickets issued to neighbours' clients",
        r.tickets_issued);
  count("vw_region_crossings_refused_total", "Avatar crossings refused, here or there (logged)",
        r.crossings_refused);
  count("vw_region_crossings_unanswered_total",
        "Avatar crossings the neighbour did not answer within 2 s (logged)",
        r.crossings_unanswered);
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
