// Interest management per client (interest.hpp has the model).
#include "vw/server/interest.hpp"

#include <algorithm>
#include <cmath>

#include "vw/geometry/quaternion.hpp"
#include "vw/world/world.hpp"

namespace vw::server {

namespace {

constexpr std::uint32_t kNone = ~std::uint32_t{0};
constexpr int kRaysPerUnit = 5;

}  // namespace

void InterestIndex::build(std::span<const InterestEntity> entities,
                          std::span<const InterestUnit> units, std::uint32_t max_entity) {
  index_of.assign(max_entity, kNone);
  changed.clear();
  cullable.clear();
  for (std::uint32_t i = 0; i < entities.size(); ++i) {
    const InterestEntity& e = entities[i];
    if (e.entity < max_entity) index_of[e.entity] = i;
    if (e.changed) changed.push_back(i);
    if (e.unit < units.size() && units[e.unit].cullable) cullable.push_back(i);
  }
}

ClientInterest::ClientInterest(const InterestConfig& config, std::uint64_t client_id)
    : cfg_(config), client_(client_id) {
  const float half = glm::radians(cfg_.fov_degrees) * 0.5f;
  set_view(-half, half, half, -half);
}

void ClientInterest::set_view(float fov_left, float fov_right, float fov_up, float fov_down) {
  // Half-angles past 89 degrees are taken as 89: the cone test is in tangents.
  const float lim = glm::radians(89.0f);
  tan_left_ = std::tan(std::clamp(fov_left, -lim, lim));
  tan_right_ = std::tan(std::clamp(fov_right, -lim, lim));
  tan_down_ = std::tan(std::clamp(fov_down, -lim, lim));
  tan_up_ = std::tan(std::clamp(fov_up, -lim, lim));
}

// Inside the client's view frustum (no near or far plane): in the head's frame the eye looks down
// -z, x right, y up (docs/GEOMETRY.md).
bool ClientInterest::in_view(const Pose& head, const Vec3& to) const {
  const Vec3 v = rotate(conjugate(head.q), to);
  const float depth = -v.z;
  if (depth <= 0.0f) return false;
  return v.x >= tan_left_ * depth && v.x <= tan_right_ * depth && v.y >= tan_down_ * depth &&
         v.y <= tan_up_ * depth;
}

bool ClientInterest::culled(std::uint32_t unit_key) const {
  return unit_key >= units_.size() || !units_[unit_key].relevant;
}

void ClientInterest::grow(std::uint32_t max_entity, std::uint32_t max_key) {
  if (entities_.size() < max_entity) entities_.resize(max_entity);
  if (units_.size() < max_key) units_.resize(max_key);
}

// Up to rays_per_client rays this tick: the candidates never checked first, then round robin.
void ClientInterest::check_visibility(const InterestTick& t, const Pose& head, const World& world,
                                      InterestSelection& out) {
  const std::size_t n = t.units.size();
  if (n == 0) return;
  const std::size_t rays =
      std::clamp(cfg_.rays_per_tick / std::max<std::size_t>(1, t.clients), cfg_.min_rays_per_client,
                 std::max(cfg_.min_rays_per_client, cfg_.max_rays_per_client));
  const std::size_t max_units =
      std::max<std::size_t>(1, rays / static_cast<std::size_t>(kRaysPerUnit));
  checked_.clear();
  // Never-checked units first (a new avatar, or this client's first ticks).
  for (std::size_t i = 0; i < n && checked_.size() < max_units; ++i) {
    const InterestUnit& u = t.units[i];
    if (u.cullable && u.owner != client_ && !units_[u.key].known) {
      checked_.push_back(static_cast<std::uint32_t>(i));
    }
  }
  for (std::size_t step = 0; step < n && checked_.size() < max_units; ++step) {
    cursor_ = (cursor_ + 1) % n;
    const InterestUnit& u = t.units[cursor_];
    if (!u.cullable || u.owner == client_ || !units_[u.key].known) continue;
    checked_.push_back(static_cast<std::uint32_t>(cursor_));
  }
  if (checked_.empty()) return;

  // Five points of each sphere grown by the margin: its centre and four around it, across the
  // line of sight, so that a body half behind a corner is seen by one of them.
  const Vec3 eye = head.p;
  targets_.clear();
  for (std::uint32_t i : checked_) {
    const InterestUnit& u = t.units[i];
    const Vec3 d = u.center - eye;
    const float len = glm::length(d);
    const Vec3 f = len > 1e-4f ? d / len : Vec3(0, 0, -1);
    const Vec3 helper = std::abs(f.y) < 0.9f ? Vec3(0, 1, 0) : Vec3(1, 0, 0);
    const Vec3 a = glm::normalize(glm::cross(f, helper));
    const Vec3 b = glm::cross(f, a);
    const float r = u.radius + cfg_.visibility_margin;
    targets_.push_back(u.center);
    targets_.push_back(u.center + r * a);
    targets_.push_back(u.center - r * a);
    targets_.push_back(u.center + r * b);
    targets_.push_back(u.center - r * b);
  }
  visible_.assign(targets_.size(), 0);
  QueryFilter filter;
  filter.stationary_only = true;
  world.visibility(eye, targets_, visible_, filter);
  out.rays += targets_.size();

  for (std::size_t k = 0; k < checked_.size(); ++k) {
    const InterestUnit& u = t.units[checked_[k]];
    UnitState& us = units_[u.key];
    bool seen = false;
    for (int j = 0; j < kRaysPerUnit; ++j) seen = seen || visible_[k * kRaysPerUnit + j] != 0;
    us.known = 1;
    if (seen) {
      us.last_seen = t.now;
      us.relevant = 1;
    } else if (t.now - us.last_seen >= cfg_.hide_after) {
      us.relevant = 0;
    }
  }
}

void ClientInterest::select(const InterestTick& t, const Pose& head,
                            const net::SnapshotSender& sender, const World& world,
                            std::size_t max_bytes_cap, InterestSelection& out) {
  out.send.clear();
  out.removed.clear();
  out.rays = out.relevant = out.culled = out.dirty = 0;
  const InterestIndex& ix = *t.index;
  out.skip = false;
  std::uint32_t max_key = 0;
  for (const InterestUnit& u : t.units) max_key = std::max(max_key, u.key + 1);
  grow(t.max_entity, max_key);
  for (const InterestUnit& u : t.units) {
    UnitState& us = units_[u.key];
    if (us.owner != u.owner) us = UnitState{.owner = u.owner};  // a new avatar in a reused slot
  }

  // The byte budget: a token bucket of budget_kbps, at most burst_seconds' worth saved up.
  const double rate = cfg_.budget_kbps * 1000.0 / 8.0;
  const double dt = last_now_ < 0 ? t.dt : std::clamp(t.now - last_now_, 0.0, 0.25);
  last_now_ = t.now;
  tokens_ = std::min(tokens_ + rate * dt, std::max(rate * cfg_.burst_seconds, rate * t.dt));
  out.max_bytes = tokens_ > 0 ? std::min(static_cast<std::size_t>(tokens_), max_bytes_cap) : 0;

  if (cfg_.cull_avatars || cfg_.cull_bodies) check_visibility(t, head, world, out);

  // Which entities the client may need: all of them when the next snapshot is full, else the
  // ones that changed this tick (plus those still dirty from before).
  const bool full = sender.full_at(t.tick);
  if (full || !seeded_) {
    for (auto& es : entities_) es.dirty = 0;
    dirty_list_.clear();
    for (const InterestEntity& e : t.entities) {
      entities_[e.entity].dirty = 1;
      dirty_list_.push_back(e.entity);
    }
    seeded_ = true;
  } else {
    for (std::uint32_t i : ix.changed) {
      const InterestEntity& e = t.entities[i];
      if (!entities_[e.entity].dirty) {
        entities_[e.entity].dirty = 1;
        dirty_list_.push_back(e.entity);
      }
    }
  }
  const auto& entity_index = ix.index_of;

  // Culled units' entities leave (and are removed on the client until it has acknowledged a
  // snapshot that removed them); relevant ones come back dirty.
  const std::uint32_t acked = sender.acknowledged_tick();
  out.relevant = t.entities.size() - ix.cullable.size();
  for (std::uint32_t i : ix.cullable) {
    const InterestEntity& e = t.entities[i];
    const InterestUnit& u = t.units[e.unit];
    EntityState& es = entities_[e.entity];
    const bool relevant = !u.cullable || u.owner == client_ || units_[u.key].relevant;
    if (relevant) {
      ++out.relevant;
      if (es.removing) {
        es.removing = 0;
        if (!es.dirty) {
          es.dirty = 1;
          dirty_list_.push_back(e.entity);
        }
      }
    } else {
      ++out.culled;
      if (es.held && !es.removing) {
        es.removing = 1;
        es.removed_tick = 0;
        removing_list_.push_back(e.entity);
      }
      es.held = 0;
    }
  }
  // The removals still unconfirmed (sent in a tick the client has not acknowledged yet).
  std::erase_if(removing_list_, [&](std::uint32_t ent) {
    EntityState& es = entities_[ent];
    if (!es.removing) return true;
    if (es.removed_tick != 0 && acked >= es.removed_tick) {
      es.removing = 0;
      return true;
    }
    return false;
  });
  // Removals already under way keep their place (every snapshot from the first one that carried
  // a removal carries it until acknowledged); new ones fill what is left of the cap.
  for (int pass = 0; pass < 2; ++pass) {
    for (std::uint32_t ent : removing_list_) {
      if (out.removed.size() >= net::kMaxRemovedPerTick) break;
      if ((entities_[ent].removed_tick != 0) == (pass == 0)) out.removed.push_back(ent);
    }
  }
  std::sort(out.removed.begin(), out.removed.end());

  // Saving up budget this tick: nothing to rank.
  const double silent = t.now - last_snapshot_;
  const double header = static_cast<double>(net::snapshot_envelope_bytes(0, out.removed.size()));
  if (tokens_ < header + static_cast<double>(cfg_.min_payload) && silent < cfg_.max_silence &&
      !dirty_list_.empty()) {
    out.dirty = dirty_list_.size();
    out.skip = true;
    return;
  }

  // Rank the dirty, relevant entities; forget the ones the client holds already.
  sender.unsettled_states(states_);
  auto settled = [&](std::uint32_t ent, const net::QuantisedPose& q) {
    if (states_.empty()) return false;
    for (const net::TickState* st : states_) {
      if (!st->has(ent) || st->poses[ent] != q) return false;
    }
    return true;
  };
  const Vec3 eye = head.p;
  const double floor_period = cfg_.floor_hz > 0 ? 1.0 / cfg_.floor_hz : 1e30;
  ranked_.clear();
  std::erase_if(dirty_list_, [&](std::uint32_t ent) {
    EntityState& es = entities_[ent];
    const std::uint32_t i = ent < entity_index.size() ? entity_index[ent] : kNone;
    if (i == kNone || i >= t.entities.size() || t.entities[i].entity != ent) {
      es.dirty = 0;  // gone from the world
      es.acc = 0;
      return true;
    }
    const InterestEntity& e = t.entities[i];
    const InterestUnit& u = t.units[e.unit];
    const bool relevant = !u.cullable || u.owner == client_ || units_[u.key].relevant;
    if (!relevant || es.removing) return false;  // stays dirty for when it comes back
    if (settled(ent, t.codes[i].code)) {
      es.dirty = 0;
      es.acc = 0;
      es.held = 1;
      return true;
    }
    const Vec3 to = e.position - eye;
    const float dist = glm::length(to);
    float w = 1.0f / (1.0f + dist / cfg_.reference_distance);
    w *= 1.0f + std::min(glm::length(e.position - es.sent_position), 1.0f) / 0.1f;
    if (dist < 1e-3f || in_view(head, to)) w *= cfg_.fov_boost;
    if (u.owner != 0) w *= cfg_.avatar_weight;
    es.acc += w * static_cast<float>(dt);
    const double waited = t.now - es.last_sent;
    // Overdue ones first (the larger the wait, the sooner), then by accumulated priority.
    const float key =
        waited >= floor_period ? 1e9f + static_cast<float>(std::min(waited, 1e6)) : es.acc;
    ranked_.push_back({key, i});
    return false;
  });
  out.dirty = ranked_.size();
  // Only the head of the ranking can fit the budget (a record is at least 3 bytes; moving
  // bodies' deltas are 5 to 10): select that much in linear time, then sort it.
  const std::size_t keep = std::min(ranked_.size(), out.max_bytes / 3 + 8);
  const auto by_key = [](const Ranked& a, const Ranked& b) {
    return a.key != b.key ? a.key > b.key : a.index < b.index;
  };
  const auto head_end = ranked_.begin() + static_cast<std::ptrdiff_t>(keep);
  if (keep < ranked_.size()) std::nth_element(ranked_.begin(), head_end, ranked_.end(), by_key);
  std::sort(ranked_.begin(), head_end, by_key);
  out.send.reserve(keep);
  for (std::size_t k = 0; k < keep; ++k) out.send.push_back(t.codes[ranked_[k].index]);

  if (out.send.empty() && out.removed.empty()) {
    out.skip = cfg_.idle_hz > 0 && silent < 1.0 / cfg_.idle_hz;
  } else {
    out.skip =
        tokens_ < header + static_cast<double>(cfg_.min_payload) && silent < cfg_.max_silence;
  }
}

void ClientInterest::sent(const InterestTick& t, const net::SnapshotSender& sender,
                          std::size_t part_overhead) {
  const auto& stats = sender.last_stats();
  tokens_ -= static_cast<double>(stats.bytes + stats.parts * part_overhead);
  last_snapshot_ = t.now;
  for (std::uint32_t ent : sender.last_sent()) {
    if (ent >= entities_.size()) continue;
    EntityState& es = entities_[ent];
    es.acc = 0;
    es.last_sent = t.now;
    es.held = 1;
  }
  if (const net::TickState* st = sender.state(t.tick)) {
    for (std::uint32_t ent : st->removed) {
      if (ent < entities_.size() && entities_[ent].removing && entities_[ent].removed_tick == 0) {
        entities_[ent].removed_tick = t.tick;
      }
    }
  }
  // Positions for the motion term: where the client was last told each entity is.
  for (std::uint32_t ent : sender.last_sent()) {
    if (ent >= entities_.size() || ent >= t.index->index_of.size()) continue;
    const std::uint32_t i = t.index->index_of[ent];
    if (i != kNone) entities_[ent].sent_position = t.entities[i].position;
  }
}

}  // namespace vw::server
