#include "vw/server/region/link.hpp"

#include <unistd.h>
#include <algorithm>
#include <atomic>
#include <chrono>

#include <spdlog/spdlog.h>

#include "vw/server/log_escape.hpp"

namespace vw::server::region {

HandoffLink::HandoffLink(Bus& bus, const RegionMap& map, std::uint32_t self)
    : bus_(bus), map_(map), self_(self), neighbours_(map.neighbours(self)) {}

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
    } else if (auto* q = std::get_if<OwnersQuery>(&*decoded)) {
      answer_owners(engine, *q);
    } else if (std::holds_alternative<OwnersAnswer>(*decoded)) {
      // Only a region starting asks (owners_now()); a late answer is of no use.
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

void HandoffLink::answer_owners(const HandoffEngine& engine, const OwnersQuery& q) {
  const bool to_tool = q.reply.rfind(kOwnersReplyPrefix, 0) == 0;
  if (q.to != self_ || (!to_tool && (q.from >= map_.regions.size() || q.from == self_))) {
    ++counters_.malformed;
    spdlog::warn("region {}: dropped an owners query from {} to {} (reply '{}'): not for us",
                 map_.regions[self_].name, q.from, q.to, log_escape(q.reply));
    return;
  }
  OwnersAnswer a{q.id, self_, q.from, engine.claimed(), {}};
  if (q.from < map_.regions.size()) a.believed_yours = engine.believed_owned_by(q.from);
  send(to_tool ? q.reply : handoff_subject(map_.regions[q.from].name), encode(a));
}

Result<std::vector<OwnersAnswer>> owners_now(Bus& bus, const RegionMap& map, std::uint32_t self,
                                             const std::vector<std::uint32_t>& ask, double timeout,
                                             const std::string& reply) {
  static std::atomic<std::uint64_t> sequence{0};
  const std::uint64_t id = (std::uint64_t{self} + 1) << 48 |
                           (static_cast<std::uint64_t>(::getpid()) & 0xffffff) << 24 | ++sequence;
  for (std::uint32_t r : ask) {
    if (auto ok = bus.publish(handoff_subject(map.regions.at(r).name),
                              encode(OwnersQuery{id, self, r, reply}));
        !ok) {
      return std::unexpected(ok.error());
    }
  }
  std::vector<OwnersAnswer> out;
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::duration<double>(timeout);
  while (out.size() < ask.size() && std::chrono::steady_clock::now() < deadline) {
    bus.wait(0.05);
    for (const BusMessage& m : bus.drain()) {
      auto decoded = decode(m.data);
      auto* a = decoded ? std::get_if<OwnersAnswer>(&*decoded) : nullptr;
      if (a == nullptr || a->id != id || a->to != self) continue;  // the rest is re-sent
      if (std::find(ask.begin(), ask.end(), a->from) == ask.end()) continue;
      if (std::none_of(out.begin(), out.end(), [&](const auto& o) { return o.from == a->from; })) {
        out.push_back(std::move(*a));
      }
    }
  }
  return out;
}

void HandoffLink::publish_ghosts(std::uint64_t tick, std::span<const IndexedBody> owned,
                                 double now) {
  std::vector<GhostBatch> batches(map_.regions.size());
  std::vector<std::size_t> to;
  for (const auto& body : owned) {
    const std::uint32_t m = body.first;
    const bool asleep = body.second.sleeping;
    to = map_.near(self_, body.second.pose.p);
    for (std::size_t n : to) following_.insert({m, n});
    // One that left a neighbour's margin awake (thrown through, rolling away) goes on to it
    // until it sleeps, so that the neighbour's copy, which its clients see, ends where the body
    // comes to rest instead of where it left the margin.
    for (auto f = following_.lower_bound({m, 0}); f != following_.end() && f->first == m;) {
      if (std::find(to.begin(), to.end(), f->second) != to.end()) {
        ++f;
        continue;
      }
      to.push_back(f->second);
      if (asleep) {
        asleep_sent_.erase({f->second, m});  // sent now, below, as its last
        f = following_.erase(f);
      } else {
        ++f;
      }
    }
    for (std::size_t n : to) {
      const auto key = std::pair{n, m};
      if (!asleep) {
        asleep_sent_.erase(key);
      } else if (auto at = asleep_sent_.find(key);
                 at != asleep_sent_.end() && now - at->second < kSleepingGhostRefresh) {
        continue;  // asleep where the neighbour last heard it was
      } else {
        asleep_sent_[key] = now;
      }
      batches[n].bodies.push_back(body);
    }
    // The neighbours it is far from: awake, at kFarGhostInterval; asleep, its resting state once.
    for (std::size_t n : neighbours_) {
      if (std::find(to.begin(), to.end(), n) != to.end()) {
        far_sent_.erase({n, m});  // sent every tick there
        continue;
      }
      const auto key = std::pair{n, m};
      const auto at = far_sent_.find(key);
      if (asleep) {
        if (at == far_sent_.end()) continue;  // the neighbour has it where it sleeps
        far_sent_.erase(at);
      } else if (at != far_sent_.end() && now - at->second < kFarGhostInterval) {
        continue;
      } else {
        far_sent_[key] = now;
      }
      batches[n].bodies.push_back(body);
    }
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
