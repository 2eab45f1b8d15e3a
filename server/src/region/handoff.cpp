#include "vw/server/region/handoff.hpp"

#include <cmath>

#include <spdlog/spdlog.h>

#include "vw/server/log_escape.hpp"

namespace vw::server::region {
namespace {

bool finite(const Vec3& v) {
  return std::isfinite(v.x) && std::isfinite(v.y) && std::isfinite(v.z);
}

}  // namespace

const char* to_string(HandoffKind k) {
  switch (k) {
    case HandoffKind::Offer:
      return "Offer";
    case HandoffKind::Accept:
      return "Accept";
    case HandoffKind::Release:
      return "Release";
    case HandoffKind::Done:
      return "Done";
    case HandoffKind::Refuse:
      return "Refuse";
  }
  return "?";
}

bool valid_state(const BodyState& s) {
  const Quat& q = s.pose.q;
  const float n = q.a * q.a + q.b * q.b + q.c * q.c + q.d * q.d;
  return std::isfinite(n) && std::fabs(n - 1.0f) < 2e-4f && finite(s.pose.p) && finite(s.linear) &&
         finite(s.angular);
}

HandoffEngine::HandoffEngine(const RegionMap& map, std::uint32_t self,
                             std::vector<std::uint32_t> owners, HandoffConfig config)
    : map_(map), self_(self), config_(config), owners_(std::move(owners)) {
  mine_.resize(owners_.size());
  for (std::size_t m = 0; m < owners_.size(); ++m) mine_[m] = owners_[m] == self_ ? 1 : 0;
}

void HandoffEngine::send(HandoffKind kind, std::uint64_t id, std::uint32_t to, std::uint32_t model,
                         const BodyState& state, std::string reason) {
  outbox_.push_back({kind, id, self_, to, model, state, std::move(reason)});
}

void HandoffEngine::refuse(const HandoffMessage& m, const std::string& why) {
  ++counters_.refused;
  const std::string from =
      m.from < map_.regions.size() ? map_.regions[m.from].name : std::to_string(m.from);
  spdlog::warn("handoff: refused {} {:#x} for model {} from region {}: {}", to_string(m.kind), m.id,
               m.model, log_escape(from), why);
  // Refusing a Refuse (or a message from no region we know) would only make an echo.
  if (m.kind != HandoffKind::Refuse && m.from < map_.regions.size() && m.from != self_) {
    send(HandoffKind::Refuse, m.id, m.from, m.model, {}, why);
  }
}

void HandoffEngine::tick(double now, std::span<const std::pair<std::uint32_t, BodyState>> owned) {
  for (const auto& [model, state] : owned) {
    if (model >= mine_.size() || !mine_[model]) continue;
    if (auto o = outgoing_.find(model); o != outgoing_.end()) {
      // Offered and still simulated here: its Release carries where it is now. Unanswered for
      // hold_after, it is held where it is until the neighbour answers.
      if (o->second.released || o->second.held) continue;
      o->second.state = state;
      if (now - o->second.started >= config_.hold_after) {
        o->second.held = true;
        events_.frozen.push_back(model);
      }
      continue;
    }
    const auto target = static_cast<std::uint32_t>(map_.owner_of(state.pose.p));
    if (target == self_) continue;
    if (auto r = refused_until_.find(model); r != refused_until_.end() && r->second > now) continue;
    const std::uint64_t id = (static_cast<std::uint64_t>(self_) + 1) << 48 | ++sequence_;
    outgoing_[model] = {id, target, state, false, false, false, now, now};
    send(HandoffKind::Offer, id, target, model, state);
  }
  for (auto& [model, o] : outgoing_) {
    if (now - o.last_sent < config_.retry) continue;
    o.last_sent = now;
    send(o.released ? HandoffKind::Release : HandoffKind::Offer, o.id, o.to, model, o.state);
    if (!o.released && !o.failure_counted && now - o.started >= config_.fail_after) {
      o.failure_counted = true;
      ++counters_.failed;
      spdlog::warn(
          "handoff: region {} has not accepted model {} for {:.1f} s (handoff {:#x}); "
          "the body waits at the border and is offered again every {} s",
          map_.regions[o.to].name, model, now - o.started, o.id, config_.retry);
    }
  }
  forget_old(now);
}

void HandoffEngine::forget_old(double now) {
  std::erase_if(finished_, [&](const auto& f) { return now - f.second > config_.forget_after; });
  std::erase_if(refused_until_, [&](const auto& r) { return r.second <= now; });
  // An Accept whose Release never came (the offerer is gone) is dropped; an adopted one is
  // remembered a while longer as finished, so that a late Release still gets its Done.
  std::erase_if(incoming_, [&](const auto& i) {
    if (now - i.second.at <= config_.forget_after) return false;
    if (i.second.adopted) finished_[i.first] = now;
    return true;
  });
}

void HandoffEngine::receive(double now, const HandoffMessage& m) {
  if (m.to != self_) return refuse(m, "addressed to region " + std::to_string(m.to));
  if (m.from >= map_.regions.size() || m.from == self_) {
    return refuse(m, "the sender is not another region of the map");
  }
  // A refusal only ever takes back an offer of ours; anything else in it is ignored.
  if (m.kind == HandoffKind::Refuse) return on_refuse(now, m);
  if (m.model >= owners_.size()) {
    return refuse(m, "no movable model " + std::to_string(m.model) + " (the world has " +
                         std::to_string(owners_.size()) + ")");
  }
  switch (m.kind) {
    case HandoffKind::Offer:
      return on_offer(now, m);
    case HandoffKind::Accept:
      return on_accept(now, m);
    case HandoffKind::Release:
      return on_release(now, m);
    case HandoffKind::Done:
      return on_done(now, m);
    case HandoffKind::Refuse:
      break;
  }
  refuse(m, "unknown message kind");
}

void HandoffEngine::on_offer(double now, const HandoffMessage& m) {
  if (auto i = incoming_.find(m.id); i != incoming_.end()) {
    if (i->second.from != m.from || i->second.model != m.model) {
      return refuse(m, "handoff id reused for another model or sender");
    }
    // A repeat: the same answer again.
    if (i->second.adopted) return send(HandoffKind::Done, m.id, m.from, m.model, {});
    return send(HandoffKind::Accept, m.id, m.from, m.model, {});
  }
  if (finished_.contains(m.id)) return send(HandoffKind::Done, m.id, m.from, m.model, {});
  if (mine_[m.model]) return refuse(m, "this region owns the model");
  if (owners_[m.model] != m.from) {
    return refuse(m, "the model is owned by region " + map_.regions[owners_[m.model]].name +
                         ", not the sender");
  }
  if (!valid_state(m.state)) return refuse(m, "the body state is not finite or not unit");
  if (map_.owner_of(m.state.pose.p) != self_) {
    return refuse(m, "the body's centre is not in this region");
  }
  // An unfinished one of the same sender is stale: it offers a model once at a time, so it gave
  // that one up (a standby restarted it, or it was refused); another sender's is refused.
  std::erase_if(incoming_, [&](const auto& i) {
    return i.second.model == m.model && !i.second.adopted && i.second.from == m.from;
  });
  for (const auto& [id, other] : incoming_) {
    if (other.model == m.model && !other.adopted) {
      return refuse(m, "another handoff of the model is under way");
    }
  }
  incoming_[m.id] = {m.from, m.model, m.state, false, now};
  send(HandoffKind::Accept, m.id, m.from, m.model, {});
}

void HandoffEngine::on_accept(double now, const HandoffMessage& m) {
  auto o = outgoing_.find(m.model);
  if (o == outgoing_.end() || o->second.id != m.id || o->second.to != m.from) {
    if (finished_.contains(m.id)) return;  // a late repeat of one already done
    return refuse(m, "no such offer to the sender");
  }
  if (!o->second.released) {
    o->second.released = true;
    mine_[m.model] = 0;
    owners_[m.model] = m.from;
    events_.released.push_back(m.model);
  }
  o->second.last_sent = now;
  send(HandoffKind::Release, m.id, m.from, m.model, o->second.state);
}

void HandoffEngine::on_release(double now, const HandoffMessage& m) {
  auto i = incoming_.find(m.id);
  if (i == incoming_.end() || i->second.from != m.from || i->second.model != m.model) {
    if (finished_.contains(m.id)) return send(HandoffKind::Done, m.id, m.from, m.model, {});
    return refuse(m, "a Release this region never accepted");
  }
  if (!i->second.adopted) {
    if (!valid_state(m.state)) return refuse(m, "the body state is not finite or not unit");
    i->second.adopted = true;
    i->second.at = now;
    mine_[m.model] = 1;
    owners_[m.model] = self_;
    ++counters_.in;
    events_.adopted.emplace_back(m.model, m.state);
  }
  send(HandoffKind::Done, m.id, m.from, m.model, {});
}

void HandoffEngine::on_done(double now, const HandoffMessage& m) {
  auto o = outgoing_.find(m.model);
  if (o == outgoing_.end() || o->second.id != m.id || o->second.to != m.from) {
    if (finished_.contains(m.id)) return;
    return refuse(m, "no such handoff to the sender");
  }
  if (!o->second.released) return refuse(m, "Done before this region released the model");
  outgoing_.erase(o);
  finished_[m.id] = now;
  ++counters_.out;
}

void HandoffEngine::on_refuse(double now, const HandoffMessage& m) {
  auto o = outgoing_.find(m.model);
  if (o == outgoing_.end() || o->second.id != m.id || o->second.to != m.from) return;
  if (o->second.released) {
    // The neighbour neither holds nor remembers this handoff: the body is nobody's but in our
    // Release, so it comes back here rather than stay in transit forever.
    spdlog::warn(
        "handoff: region {} refused the Release of model {} (handoff {:#x}): {}; it "
        "comes back here",
        map_.regions[m.from].name, m.model, m.id, log_escape(m.reason));
    ++counters_.refused_by_peer;
    mine_[m.model] = 1;
    owners_[m.model] = self_;
    events_.adopted.emplace_back(m.model, o->second.state);
    outgoing_.erase(o);
    return;
  }
  spdlog::warn("handoff: region {} refused model {} (handoff {:#x}): {}; it stays here",
               map_.regions[m.from].name, m.model, m.id, log_escape(m.reason));
  ++counters_.refused_by_peer;
  if (o->second.held) events_.thawed.push_back(m.model);
  outgoing_.erase(o);
  refused_until_[m.model] = now + config_.refused_wait;
}

void HandoffEngine::note_owner(std::uint32_t model, std::uint32_t region) {
  if (model < owners_.size() && region < map_.regions.size() && !mine_[model] &&
      !outgoing_.contains(model)) {
    owners_[model] = region;
  }
}

std::vector<HandoffMessage> HandoffEngine::take_outbox() {
  return std::exchange(outbox_, {});
}

HandoffEvents HandoffEngine::take_events() {
  return std::exchange(events_, {});
}

bool HandoffEngine::owns(std::uint32_t model) const {
  return model < mine_.size() && mine_[model];
}

bool HandoffEngine::frozen(std::uint32_t model) const {
  auto o = outgoing_.find(model);
  return o != outgoing_.end() && !o->second.released && o->second.held;
}

bool HandoffEngine::in_transit(std::uint32_t model) const {
  auto o = outgoing_.find(model);
  return o != outgoing_.end() && o->second.released;
}

std::vector<std::uint32_t> HandoffEngine::claimed() const {
  std::vector<std::uint32_t> out;
  for (std::uint32_t m = 0; m < mine_.size(); ++m) {
    if (mine_[m] || in_transit(m)) out.push_back(m);
  }
  return out;
}

std::vector<std::uint32_t> HandoffEngine::believed_owned_by(std::uint32_t region) const {
  std::vector<std::uint32_t> out;
  for (std::uint32_t m = 0; m < owners_.size(); ++m) {
    if (!mine_[m] && !in_transit(m) && owners_[m] == region) out.push_back(m);
  }
  return out;
}

std::size_t HandoffEngine::owned_count() const {
  std::size_t n = 0;
  for (auto v : mine_) n += v;
  return n;
}

}  // namespace vw::server::region
