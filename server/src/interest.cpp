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
                          std::span<const InterestUnit> units, std::uint32_t max_entity, float cell,
                          std::uint32_t every) {
  cell_size = cell > 0 ? cell : 1e6f;
  far_every = std::max<std::uint32_t>(1, every);
  ++builds_;
  index_of.assign(max_entity, kNone);
  if (last_changed_.size() < max_entity) last_changed_.resize(max_entity, 0);
  changed.clear();
  cullable.clear();
  sort_.clear();
  for (std::uint32_t i = 0; i < entities.size(); ++i) {
    const InterestEntity& e = entities[i];
    if (e.entity < max_entity) index_of[e.entity] = i;
    if (e.changed) {
      changed.push_back(i);
      if (e.entity < max_entity) last_changed_[e.entity] = builds_;
    }
    if (e.unit < units.size() && units[e.unit].cullable) cullable.push_back(i);
    const auto cx = static_cast<std::uint32_t>(cell_coord(e.position.x));
    const auto cz = static_cast<std::uint32_t>(cell_coord(e.position.z));
    sort_.push_back({(std::uint64_t{cx} << 32) | cz, i});
  }
  // Cells in key order, entities in index order within each: the same for any thread count.
  std::sort(sort_.begin(), sort_.end());
  cells.clear();
  cell_recent.clear();
  cell_entities.clear();
  cell_entity.clear();
  cell_changed.clear();
  cell_of.resize(entities.size());
  for (std::size_t k = 0; k < sort_.size();) {
    Cell c;
    const std::uint64_t key = sort_[k].first;
    c.x = static_cast<std::int32_t>(static_cast<std::uint32_t>(key >> 32));
    c.z = static_cast<std::int32_t>(static_cast<std::uint32_t>(key));
    c.key = key;
    c.phase = static_cast<std::uint32_t>((key * 0x9E3779B97F4A7C15ull) >> 40);
    c.recent_begin = static_cast<std::uint32_t>(cell_recent.size());
    c.begin = static_cast<std::uint32_t>(cell_entities.size());
    const auto id = static_cast<std::uint32_t>(cells.size());
    for (; k < sort_.size() && sort_[k].first == key; ++k) {
      const std::uint32_t i = sort_[k].second;
      cell_of[i] = id;
      cell_entities.push_back(i);
      const std::uint32_t ent = entities[i].entity;
      cell_entity.push_back(ent);
      cell_changed.push_back(ent < max_entity ? last_changed_[ent] : 0);
      if (ent < max_entity && last_changed_[ent] != 0 && builds_ - last_changed_[ent] < far_every) {
        cell_recent.push_back(i);
      }
    }
    c.recent_end = static_cast<std::uint32_t>(cell_recent.size());
    c.end = static_cast<std::uint32_t>(cell_entities.size());
    cells.push_back(c);
  }
  // Units: their entities, and a generation that moves when a unit comes, goes or changes hands.
  unit_begin.assign(units.size() + 1, 0);
  for (const InterestEntity& e : entities) {
    if (e.unit < units.size()) ++unit_begin[e.unit + 1];
  }
  for (std::size_t u = 0; u < units.size(); ++u) unit_begin[u + 1] += unit_begin[u];
  unit_entities.resize(unit_begin.back());
  std::vector<std::uint32_t>& fill = sort_scratch_;
  fill.assign(unit_begin.begin(), unit_begin.end() - 1);
  for (std::uint32_t i = 0; i < entities.size(); ++i) {
    if (entities[i].unit < units.size()) unit_entities[fill[entities[i].unit]++] = i;
  }
  std::uint64_t h = 1469598103934665603ull;
  max_unit_key = 0;
  for (const InterestUnit& u : units) {
    max_unit_key = std::max(max_unit_key, u.key + 1);
    for (std::uint64_t v : {std::uint64_t{u.key}, u.owner, std::uint64_t{u.cullable}}) {
      h = (h ^ v) * 1099511628211ull;
    }
  }
  if (h != units_hash_) ++unit_generation;
  units_hash_ = h;
}

std::uint32_t InterestIndex::find_cell(std::int32_t x, std::int32_t z) const {
  const std::uint64_t key =
      (std::uint64_t{static_cast<std::uint32_t>(x)} << 32) | static_cast<std::uint32_t>(z);
  const auto it = std::lower_bound(cells.begin(), cells.end(), key,
                                   [](const Cell& c, std::uint64_t k) { return c.key < k; });
  return it != cells.end() && it->key == key ? static_cast<std::uint32_t>(it - cells.begin())
                                             : kNone;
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
  return unit_key >= unit_relevant_.size() || !unit_relevant_[unit_key];
}

void ClientInterest::grow(std::uint32_t max_entity, std::uint32_t max_key) {
  if (entities_.size() < max_entity) {
    entities_.resize(max_entity);
    settled_at_.resize(max_entity, 0);
  }
  if (units_.size() < max_key) {
    units_.resize(max_key);
    unit_relevant_.resize(max_key, 0);
  }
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
  // Never-checked units first (a new avatar, or this client's first ticks); the scan runs only
  // while some may remain.
  for (std::size_t i = 0; unknown_left_ && i < n && checked_.size() < max_units; ++i) {
    const InterestUnit& u = t.units[i];
    if (u.cullable && u.owner != client_ && !units_[u.key].known) {
      checked_.push_back(static_cast<std::uint32_t>(i));
    }
  }
  unknown_left_ = checked_.size() >= max_units;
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
    std::uint8_t& relevant = unit_relevant_[u.key];
    const std::uint8_t was = relevant;
    if (seen) {
      us.last_seen = t.now;
      relevant = 1;
    } else if (t.now - us.last_seen >= cfg_.hide_after) {
      relevant = 0;
    }
    if (relevant != was) {
      flipped_.push_back(checked_[k]);
      const std::size_t n_ent =
          t.index->unit_begin[checked_[k] + 1] - t.index->unit_begin[checked_[k]];
      culled_entities_ = relevant ? culled_entities_ - std::min(culled_entities_, n_ent)
                                  : culled_entities_ + n_ent;
    }
  }
}

bool ClientInterest::near_cell(const InterestIndex::Cell& c) const {
  return std::abs(c.x - cell_x_) <= cfg_.near_cells && std::abs(c.z - cell_z_) <= cfg_.near_cells;
}

std::uint32_t ClientInterest::bucket_of(const InterestTick& t, std::uint32_t index) const {
  const InterestIndex& ix = *t.index;
  const InterestIndex::Cell& c = ix.cells[ix.cell_of[index]];
  if (ix.far_every <= 1 || near_cell(c)) return 0;
  // Staggered by client as well as by cell, so that the far work is spread over the ticks.
  return 1 + (c.phase + static_cast<std::uint32_t>(client_ * 0x9E3779B97F4A7C15ull >> 40)) %
                 ix.far_every;
}

void ClientInterest::mark_dirty(const InterestTick& t, std::uint32_t index) {
  const std::uint32_t ent = t.entities[index].entity;
  settled_at_[ent] &= kQueued;
  if (queued(ent)) return;
  // Near: the walk finds it (unsettled); far: it waits for its cell's ticks.
  if (const std::uint32_t b = bucket_of(t, index); b != 0) mark_dirty_in(ent, b);
}

void ClientInterest::find_near(const InterestIndex& ix) {
  near_.clear();
  if (ix.far_every <= 1) {
    for (const InterestIndex::Cell& c : ix.cells) near_.emplace_back(c.begin, c.end);
    return;
  }
  for (std::int32_t dx = -cfg_.near_cells; dx <= cfg_.near_cells; ++dx) {
    for (std::int32_t dz = -cfg_.near_cells; dz <= cfg_.near_cells; ++dz) {
      const std::uint32_t c = ix.find_cell(cell_x_ + dx, cell_z_ + dz);
      if (c != kNone) near_.emplace_back(ix.cells[c].begin, ix.cells[c].end);
    }
  }
}

void ClientInterest::leave_cells(const InterestTick& t, std::int32_t old_x, std::int32_t old_z) {
  const InterestIndex& ix = *t.index;
  if (ix.far_every <= 1) return;
  for (std::int32_t dx = -cfg_.near_cells; dx <= cfg_.near_cells; ++dx) {
    for (std::int32_t dz = -cfg_.near_cells; dz <= cfg_.near_cells; ++dz) {
      const std::uint32_t c = ix.find_cell(old_x + dx, old_z + dz);
      if (c == kNone || near_cell(ix.cells[c])) continue;
      const std::uint32_t b = bucket_of(t, ix.cell_entities[ix.cells[c].begin]);
      for (std::uint32_t k = ix.cells[c].begin; k < ix.cells[c].end; ++k) {
        const std::uint32_t ent = t.entities[ix.cell_entities[k]].entity;
        if (!queued(ent) && unsettled(ix, ent)) mark_dirty_in(ent, b);
      }
    }
  }
}

void ClientInterest::mark_dirty_in(std::uint32_t ent, std::uint32_t bucket) {
  settled_at_[ent] |= kQueued;
  dirty_[bucket].push_back(ent);
  ++dirty_count_;
}

void ClientInterest::update_entities_of(const InterestTick& t, std::uint32_t unit) {
  const InterestIndex& ix = *t.index;
  for (std::uint32_t k = ix.unit_begin[unit]; k < ix.unit_begin[unit + 1]; ++k) {
    const std::uint32_t i = ix.unit_entities[k];
    const InterestEntity& e = t.entities[i];
    const InterestUnit& u = t.units[e.unit];
    EntityState& es = entities_[e.entity];
    const bool relevant = !u.cullable || u.owner == client_ || unit_relevant_[u.key];
    if (relevant) {
      if (es.removing) {
        es.removing = 0;
        mark_dirty(t, i);
      }
    } else {
      if (es.held && !es.removing) {
        es.removing = 1;
        es.removed_tick = 0;
        removing_list_.push_back(e.entity);
      }
      es.held = 0;
    }
  }
}

void ClientInterest::select(const InterestTick& t, const Pose& head,
                            const net::SnapshotSender& sender, const World& world,
                            std::size_t max_bytes_cap, InterestSelection& out) {
  out.send.clear();
  out.removed.clear();
  out.rays = out.relevant = out.culled = out.dirty = out.ranked = 0;
  const InterestIndex& ix = *t.index;
  out.skip = false;
  grow(t.max_entity, ix.max_unit_key);
  if (dirty_.size() != 1 + ix.far_every) {
    // The grid's settings changed (or first tick): everything dirty starts again in its bucket.
    dirty_.assign(1 + ix.far_every, {});
    dirty_count_ = 0;
    seeded_ = false;
  }
  const std::int32_t old_x = cell_x_, old_z = cell_z_;
  const bool had_cell = have_cell_;
  cell_x_ = ix.cell_coord(head.p.x);
  cell_z_ = ix.cell_coord(head.p.z);
  have_cell_ = true;
  const std::uint32_t mark_phase = 1 + t.tick % ix.far_every;
  flipped_.clear();
  if (ix.unit_generation != unit_generation_) {
    // Units came, went or changed hands: the entities of the units new to this client (not
    // present at its last scan, or with another owner) are looked at again; the others' relevance
    // has not changed. (All of them, at every join, cost every client O(entities).)
    const std::uint64_t previous = unit_generation_;
    unit_generation_ = ix.unit_generation;
    unknown_left_ = true;
    culled_entities_ = 0;
    for (std::uint32_t k = 0; k < t.units.size(); ++k) {
      const InterestUnit& u = t.units[k];
      UnitState& us = units_[u.key];
      const bool fresh = us.owner != u.owner || us.scanned != previous;
      if (us.owner != u.owner) {  // a new avatar, a reused slot
        us = UnitState{.owner = u.owner};
        unit_relevant_[u.key] = 0;
      }
      us.scanned = unit_generation_;
      if (fresh) flipped_.push_back(k);
      if (u.cullable && u.owner != client_ && !unit_relevant_[u.key]) {
        culled_entities_ += ix.unit_begin[k + 1] - ix.unit_begin[k];
      }
    }
  }

  // The byte budget: a token bucket of budget_kbps, at most burst_seconds' worth saved up.
  const double rate = cfg_.budget_kbps * 1000.0 / 8.0;
  const double dt = last_now_ < 0 ? t.dt : std::clamp(t.now - last_now_, 0.0, 0.25);
  last_now_ = t.now;
  tokens_ = std::min(tokens_ + rate * dt, std::max(rate * cfg_.burst_seconds, rate * t.dt));
  out.max_bytes = tokens_ > 0 ? std::min(static_cast<std::size_t>(tokens_), max_bytes_cap) : 0;

  if (cfg_.cull_avatars || cfg_.cull_bodies) check_visibility(t, head, world, out);

  // Which entities the client may need: all of them when the next snapshot is full (near ones
  // unsettled, for the walk; far ones queued), else those that changed lately in this tick's far
  // cells (plus those still queued from before). The near cells' are found by the walk below.
  const bool full = sender.full_at(t.tick);
  if (full || !seeded_) {
    std::fill(settled_at_.begin(), settled_at_.end(), std::uint32_t{0});
    for (auto& b : dirty_) b.clear();
    dirty_count_ = 0;
    for (std::uint32_t i = 0; i < t.entities.size(); ++i) mark_dirty(t, i);
    seeded_ = true;
  } else {
    if (had_cell && (old_x != cell_x_ || old_z != cell_z_)) leave_cells(t, old_x, old_z);
    for (const InterestIndex::Cell& c : ix.cells) {
      if (c.recent_begin == c.recent_end) continue;
      // One bucket for the whole cell (bucket_of depends only on the cell).
      const std::uint32_t b = bucket_of(t, ix.cell_recent[c.recent_begin]);
      if (b == 0 || b != mark_phase) continue;
      for (std::uint32_t k = c.recent_begin; k < c.recent_end; ++k) {
        const std::uint32_t ent = t.entities[ix.cell_recent[k]].entity;
        if (!queued(ent) && unsettled(ix, ent)) mark_dirty_in(ent, b);
      }
    }
  }
  find_near(ix);
  const auto& entity_index = ix.index_of;

  // Culled units' entities leave (and are removed on the client until it has acknowledged a
  // snapshot that removed them); relevant ones come back dirty. Only units whose relevance may
  // have changed are looked at.
  const std::uint32_t acked = sender.acknowledged_tick();
  for (std::uint32_t unit : flipped_) update_entities_of(t, unit);
  out.culled = std::min(culled_entities_, t.entities.size());
  out.relevant = t.entities.size() - out.culled;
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

  // Saving up budget this tick: nothing to rank. (Near candidates may wait: the last walk left
  // some, or something in the near cells changed lately.)
  bool near_changed = near_waiting_;
  for (std::size_t r = 0; r < near_.size() && !near_changed; ++r) {
    const InterestIndex::Cell& c = ix.cells[ix.cell_of[ix.cell_entities[near_[r].first]]];
    near_changed = c.recent_begin != c.recent_end;
  }
  const double silent = t.now - last_snapshot_;
  const double header = static_cast<double>(net::snapshot_envelope_bytes(0, out.removed.size()));
  if (tokens_ < header + static_cast<double>(cfg_.min_payload) && silent < cfg_.max_silence &&
      (dirty_count_ != 0 || near_changed)) {
    out.dirty = dirty_count_;
    out.skip = true;
    return;
  }

  // Rank the unsettled, relevant entities of the near cells (the walk) and the queued ones of
  // this tick's far cells; forget the ones the client holds already.
  const std::uint32_t build = ix.build_number();
  const Vec3 eye = head.p;
  const double floor_period = cfg_.floor_hz > 0 ? 1.0 / cfg_.floor_hz : 1e30;
  ranked_.clear();
  // Far buckets take turns by ranking round, not by tick: ticks skipped to save budget could
  // otherwise fall on the same bucket every time.
  phase_ = 1 + rounds_++ % ix.far_every;
  // Nearly overdue (the floor rate) far entities wait in bucket 0, ranked every tick.
  const double due = floor_period - 0.2;
  const std::uint32_t buckets[2] = {0, ix.far_every > 1 ? phase_ : 0};
  // What the budget can carry this tick, in records (a record is at least 3 bytes; half the
  // recent mean leaves room to spare).
  const double record_bytes = std::max(3.0, 0.5 * record_bytes_);
  const std::size_t sendable =
      static_cast<std::size_t>(static_cast<double>(out.max_bytes) / record_bytes) + 8;
  // A crowd (every avatar near every other) is ranked in turns: the walk stops at this many
  // candidates, and a queue of more is ranked a slice a tick, each candidate gaining as many
  // ticks' priority as a turn takes, so a client's cost per tick follows its budget, not the
  // crowd. The slice is sized by the mean record itself (the margin is the head's, above):
  // twice what the budget carries.
  const std::size_t carried =
      static_cast<std::size_t>(static_cast<double>(out.max_bytes) / std::max(3.0, record_bytes_)) +
      8;
  const std::size_t slice = std::max(cfg_.min_ranked_per_tick, cfg_.ranked_per_sendable * carried);
  // A candidate's priority, gained over `scale` ticks, and its place in the ranking.
  const auto weigh = [&](EntityState& es, std::uint32_t i, const InterestUnit& u, double waited,
                         float scale) {
    const InterestEntity& e = t.entities[i];
    const Vec3 to = e.position - eye;
    const float dist = glm::length(to);
    float w = 1.0f / (1.0f + dist / cfg_.reference_distance);
    w *= 1.0f + std::min(glm::length(e.position - es.sent_position), 1.0f) / 0.1f;
    if (dist < 1e-3f || in_view(head, to)) w *= cfg_.fov_boost;
    if (u.owner != 0) w *= cfg_.avatar_weight;
    es.acc += w * static_cast<float>(dt) * scale;
    // Overdue ones first (the larger the wait, the sooner), then by accumulated priority.
    const float key =
        waited >= floor_period ? 1e9f + static_cast<float>(std::min(waited, 1e6)) : es.acc;
    ranked_.push_back({key, i});
  };
  // Queued (far) entities: bucket 0 (nearly overdue) and this tick's far phase.
  for (int pass = 0; pass < (ix.far_every > 1 ? 2 : 1); ++pass) {
    const std::uint32_t bucket = buckets[pass];
    std::vector<std::uint32_t>& waiting = dirty_[bucket];
    if (waiting.empty()) continue;
    const std::size_t slices = std::max<std::size_t>(1, (waiting.size() + slice - 1) / slice);
    // A far cell is looked at every far_every ticks: it gains that many ticks' priority.
    const float scale =
        (bucket == 0 ? 1.0f : static_cast<float>(ix.far_every)) * static_cast<float>(slices);
    // Each candidate's state is a cache line of its own (neighbours are far apart in entity
    // numbers): asked for all at once, the misses overlap instead of coming one by one.
    for (std::size_t k = 0, n = std::min(waiting.size(), slice); k < n; ++k) {
      __builtin_prefetch(&entities_[waiting[k]]);
    }
    const auto rank = [&](std::uint32_t ent) {
      EntityState& es = entities_[ent];
      const std::uint32_t i = ent < entity_index.size() ? entity_index[ent] : kNone;
      const auto leave = [&] {
        settled_at_[ent] &= ~kQueued;
        --dirty_count_;
        return true;
      };
      if (i == kNone || i >= t.entities.size() || t.entities[i].entity != ent) {
        es.acc = 0;  // gone from the world
        return leave();
      }
      const InterestUnit& u = t.units[t.entities[i].unit];
      const bool relevant = !u.cullable || u.owner == client_ || unit_relevant_[u.key];
      if (!relevant || es.removing) return false;  // stays dirty for when it comes back
      if (sender.settled(ent, t.codes[i].code)) {
        es.acc = 0;
        es.held = 1;
        settled_at_[ent] = build;
        return leave();
      }
      const std::uint32_t cell_bucket = bucket_of(t, i);
      if (cell_bucket == 0) return leave();  // it came near, or the client did: the walk's now
      const double waited = t.now - es.last_sent;
      const std::uint32_t b = waited >= due ? 0 : cell_bucket;
      if (b != bucket) {
        dirty_[b].push_back(ent);
        if (b != 0) return true;  // ranked in its own cell's ticks
      }
      weigh(es, i, u, waited, scale);
      return b != bucket;  // nearly overdue: it waits in bucket 0 from now on
    };
    if (slices == 1) {
      std::erase_if(waiting, rank);
    } else {
      // This tick's slice is the front; what stays of it goes to the back, behind the next one.
      const auto end = waiting.begin() + static_cast<std::ptrdiff_t>(slice);
      const auto kept = std::remove_if(waiting.begin(), end, rank);
      const auto stays = kept - waiting.begin();
      waiting.erase(kept, end);
      std::rotate(waiting.begin(), waiting.begin() + stays, waiting.end());
    }
  }
  // The near walk: from where the last one stopped, over the near cells' entities laid end to
  // end, until it holds a slice of candidates or has been round once. An entity is a candidate
  // when it changed (the index's shared tick) since this client last found it settled.
  std::size_t total = 0;
  for (const auto& r : near_) total += r.second - r.first;
  std::size_t found = 0, walked = 0;
  if (total > 0) {
    // First the cheap test on what is read in order (the index's entities and their last-changed
    // builds, this client's settled words), then the candidates' own state, asked for at once so
    // that the misses overlap.
    walk_.clear();
    std::size_t at = near_cursor_ % total, r = 0;
    while (at >= near_[r].second - near_[r].first) {
      at -= near_[r].second - near_[r].first;
      ++r;
    }
    std::size_t k = near_[r].first + at;
    for (; walked < total && walk_.size() < slice; ++walked, ++k) {
      if (k == near_[r].second) {
        r = (r + 1) % near_.size();
        k = near_[r].first;
      }
      const std::uint32_t s_at = settled_at_[ix.cell_entity[k]];
      if ((s_at & kQueued) != 0 || (s_at != 0 && ix.cell_changed[k] <= s_at)) continue;
      walk_.push_back(ix.cell_entities[k]);
      __builtin_prefetch(&entities_[ix.cell_entity[k]]);
    }
    const float scale = static_cast<float>(near_rounds_);
    for (std::uint32_t i : walk_) {
      const std::uint32_t ent = t.entities[i].entity;
      const InterestUnit& u = t.units[t.entities[i].unit];
      EntityState& es = entities_[ent];
      const bool relevant = !u.cullable || u.owner == client_ || unit_relevant_[u.key];
      if (!relevant || es.removing) continue;  // stays unsettled for when it comes back
      if (sender.settled(ent, t.codes[i].code)) {
        es.acc = 0;
        es.held = 1;
        settled_at_[ent] = build;
        continue;
      }
      weigh(es, i, u, t.now - es.last_sent, scale);
      ++found;
    }
    near_cursor_ = (near_cursor_ % total) + walked;
    near_walked_ += walked;
    if (near_walked_ >= total) {
      // Round once: the next walk's candidates gain as many ticks' priority as this one took.
      near_rounds_ = std::max<std::uint32_t>(1, rounds_ - near_round_);
      near_round_ = rounds_;
      near_walked_ = 0;
    }
  }
  near_waiting_ = found > 0 || walked < total;
  out.dirty = dirty_count_ + found;
  out.ranked = ranked_.size();
  // Only the head of the ranking can fit the budget: select that much in linear time, then sort
  // it.
  const std::size_t keep = std::min(ranked_.size(), sendable);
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
  if (stats.sent > 0) {
    const double mean =
        static_cast<double>(stats.data_bits) / 8.0 / static_cast<double>(stats.sent);
    record_bytes_ = 0.8 * record_bytes_ + 0.2 * mean;
  }
  for (std::uint32_t ent : sender.last_sent()) {
    if (ent >= entities_.size()) continue;
    EntityState& es = entities_[ent];
    es.acc = 0;
    es.last_sent = t.now;
    es.held = 1;
  }
  for (std::uint32_t ent : sender.last_removed()) {
    if (ent < entities_.size() && entities_[ent].removing && entities_[ent].removed_tick == 0) {
      entities_[ent].removed_tick = t.tick;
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
