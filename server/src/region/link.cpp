#include "vw/server/region/link.hpp"

#include <spdlog/spdlog.h>

namespace vw::server::region {

HandoffLink::HandoffLink(Bus& bus, const RegionMap& map, std::uint32_t self)
    : bus_(bus), map_(map), self_(self) {}

Result<void> HandoffLink::start() {
  const std::string& name = map_.regions[self_].name;
  if (auto r = bus_.subscribe(handoff_subject(name)); !r) return r;
  if (auto r = bus_.subscribe(ghost_subject(name)); !r) return r;
  return bus_.flush();
}

void HandoffLink::send(std::string_view subject, const std::vector<std::uint8_t>& bytes) {
  if (!bus_.publish(subject, bytes)) ++counters_.publish_failed;
}

void HandoffLink::send_avatar(const AvatarMessage& m) {
  std::visit(
      [&](const auto& v) {
        if (v.to < map_.regions.size()) send(handoff_subject(map_.regions[v.to].name), encode(v));
      },
      m);
}

void HandoffLink::pump(HandoffEngine& engine, double now, std::vector<GhostBatch>& ghosts,
                       std::vector<AvatarMessage>* avatars) {
  for (const BusMessage& m : bus_.drain()) {
    auto decoded = decode(m.data);
    if (!decoded) {
      ++counters_.malformed;
      spdlog::warn("region {}: dropped a message on {}: {}", map_.regions[self_].name, m.subject,
                   decoded.error().message);
      continue;
    }
    if (auto* h = std::get_if<HandoffMessage>(&*decoded)) {
      engine.receive(now, *h);
    } else if (auto* r = std::get_if<AvatarRequest>(&*decoded)) {
      if (r->to != self_ || r->from >= map_.regions.size() || r->from == self_) {
        ++counters_.malformed;
      } else if (avatars) {
        avatars->emplace_back(std::move(*r));
      }
    } else if (auto* t = std::get_if<AvatarTicket>(&*decoded)) {
      if (t->to != self_ || t->from >= map_.regions.size() || t->from == self_) {
        ++counters_.malformed;
      } else if (avatars) {
        avatars->emplace_back(std::move(*t));
      }
    } else {
      auto& g = std::get<GhostBatch>(*decoded);
      if (g.from >= map_.regions.size() || g.from == self_) {
        ++counters_.malformed;
        continue;
      }
      counters_.ghosts_received += g.bodies.size();
      for (const auto& [model, state] : g.bodies) engine.note_owner(model, g.from);
      ghosts.push_back(std::move(g));
    }
  }
  for (const HandoffMessage& m : engine.take_outbox()) {
    send(handoff_subject(map_.regions[m.to].name), encode(m));
  }
}

void HandoffLink::publish_ghosts(std::uint64_t tick, std::span<const IndexedBody> owned) {
  std::vector<GhostBatch> batches(map_.regions.size());
  for (const auto& body : owned) {
    for (std::size_t n : map_.near(self_, body.second.pose.p)) batches[n].bodies.push_back(body);
  }
  for (std::size_t n = 0; n < batches.size(); ++n) {
    if (batches[n].bodies.empty()) continue;
    batches[n].from = self_;
    batches[n].tick = tick;
    counters_.ghosts_sent += batches[n].bodies.size();
    send(ghost_subject(map_.regions[n].name), encode(batches[n]));
  }
}

}  // namespace vw::server::region
