// Snapshot deltas against the newest acknowledged baseline (docs/PROTOCOL.md, "Snapshots").
#include "vw/net/snapshot.hpp"

#include <algorithm>
#include <bit>
#include <string>

#include "vw/net/frames.hpp"

namespace vw::net {

// ---- TickState --------------------------------------------------------------------------------

void TickState::set(std::uint32_t e, const QuantisedPose& q) {
  if (e >= poses.size()) {
    poses.resize(std::size_t{e} + 1);
    present.resize(std::size_t{e} + 1, 0);
  }
  if (!present[e]) {
    present[e] = 1;
    ++count;
  }
  poses[e] = q;
}

void TickState::erase(std::uint32_t e) {
  if (e < present.size() && present[e]) {
    present[e] = 0;
    --count;
  }
}

bool TickState::operator==(const TickState& o) const {
  if (count != o.count) return false;
  for (std::uint32_t e = 0; e < present.size(); ++e) {
    if (!present[e]) continue;
    if (!o.has(e) || o.poses[e] != poses[e]) return false;
  }
  return true;
}

// ---- Records ----------------------------------------------------------------------------------
// A part's data: body_count records in ascending entity order, each
//   exp-Golomb(entity - previous entity - 1)   (the first: entity itself)
//   the pose: delta form when the baseline holds the entity, else absolute form
// then zero padding to the byte.

namespace {

void write_record(BitWriter& w, const PoseCodecConfig& cfg, std::int64_t prev, std::uint32_t e,
                  const TickState* base, const QuantisedPose& q) {
  w.write_exp_golomb(static_cast<std::uint32_t>(std::int64_t{e} - prev - 1));
  if (base != nullptr && base->has(e)) {
    write_pose_delta(w, cfg, base->poses[e], q);
  } else {
    write_pose(w, cfg, q);
  }
}

// Upper bound of a record's bits with any predecessor in its part.
std::size_t record_bits_bound(const PoseCodecConfig& cfg, std::uint32_t e, const TickState* base,
                              const QuantisedPose& q, BitWriter& scratch) {
  scratch.clear();
  if (base != nullptr && base->has(e)) {
    write_pose_delta(scratch, cfg, base->poses[e], q);
  } else {
    write_pose(scratch, cfg, q);
  }
  return scratch.bit_count() + 2 * static_cast<std::size_t>(std::bit_width(std::uint64_t{e} + 1)) -
         1;
}

}  // namespace

Result<void> decode_part(const PoseCodecConfig& cfg, const proto::Snapshot& part,
                         const TickState* baseline, std::uint32_t max_entities,
                         std::vector<std::pair<std::uint32_t, QuantisedPose>>& out) {
  const auto* data = part.data();
  const std::span<const std::uint8_t> bytes =
      data ? std::span<const std::uint8_t>(data->data(), data->size())
           : std::span<const std::uint8_t>();
  BitReader r(bytes);
  std::int64_t prev = -1;
  for (std::uint32_t i = 0; i < part.body_count(); ++i) {
    const std::uint32_t gap = r.read_exp_golomb();
    if (!r.ok())
      return fail("Snapshot.data: ran out of bits in the index of record " + std::to_string(i));
    const std::int64_t e = prev + 1 + std::int64_t{gap};
    if (e >= std::int64_t{max_entities}) {
      return fail("Snapshot.data: record " + std::to_string(i) + " names entity " +
                  std::to_string(e) + ", past the limit of " + std::to_string(max_entities));
    }
    const auto ent = static_cast<std::uint32_t>(e);
    auto q = (baseline != nullptr && baseline->has(ent))
                 ? read_pose_delta(r, cfg, baseline->poses[ent])
                 : read_pose(r, cfg);
    if (!q) return fail("Snapshot.data: record " + std::to_string(i) + ": " + q.error().message);
    out.emplace_back(ent, *q);
    prev = e;
  }
  if (r.bits_left() >= 8) {
    return fail("Snapshot.data: " + std::to_string(r.bits_left() / 8) +
                " bytes left after body_count records");
  }
  if (r.bits_left() > 0 && r.read(static_cast<unsigned>(r.bits_left())) != 0) {
    return fail("Snapshot.data: padding bits are not zero");
  }
  return {};
}

Result<PoseCodecConfig> codec_from_welcome(const proto::Welcome& w) {
  PoseCodecConfig cfg;
  cfg.exact = w.exact_poses();
  if (!cfg.exact) {
    if (w.world_min() == nullptr) return fail("Welcome.world_min is missing");
    cfg.world_min = from_proto(*w.world_min());
    cfg.position_step = w.position_step();
    cfg.position_bits = w.position_bits();
    cfg.rotation_bits = w.rotation_bits();
  }
  if (auto ok = cfg.validate(); !ok) return std::unexpected(ok.error());
  return cfg;
}

// ---- Sender -----------------------------------------------------------------------------------

SnapshotSender::SnapshotSender(SenderConfig cfg) : cfg_(cfg) {}

const SnapshotSender::Delta* SnapshotSender::pending(std::uint32_t tick) const {
  const auto it = std::lower_bound(pending_.begin(), pending_.end(), tick,
                                   [](const Delta& d, std::uint32_t t) { return d.tick < t; });
  return it != pending_.end() && it->tick == tick ? &*it : nullptr;
}

void SnapshotSender::materialise(const Delta& d, TickState& out) const {
  if (d.full) {
    out.poses.clear();
    out.present.clear();
    out.count = 0;
  } else {
    out = acked_state_;
  }
  out.tick = d.tick;
  out.server_time_us = d.server_time_us;
  out.removed = d.removed;
  for (const Entry& e : d.entries) {
    if (e.present) {
      out.set(e.entity, e.q);
    } else {
      out.erase(e.entity);
    }
  }
}

std::optional<TickState> SnapshotSender::state(std::uint32_t tick) const {
  if (tick != 0 && tick == acked_) return acked_state_;
  const Delta* d = pending(tick);
  if (d == nullptr) return std::nullopt;
  TickState out;
  materialise(*d, out);
  return out;
}

bool SnapshotSender::settled(std::uint32_t entity, const QuantisedPose& q) const {
  if (acked_ == 0 || full_pending_ != 0) return false;
  if (entity < unsure_.size() && unsure_[entity] != 0) return false;  // it awaits a repeat
  if (!acked_state_.has(entity) || acked_state_.poses[entity] != q) return false;
  if (entity >= mentions_.size() || mentions_[entity] == 0) return true;
  for (const Delta& d : pending_) {
    const auto it = std::lower_bound(d.entries.begin(), d.entries.end(), entity,
                                     [](const Entry& e, std::uint32_t v) { return e.entity < v; });
    if (it != d.entries.end() && it->entity == entity && (!it->present || it->q != q)) {
      return false;
    }
  }
  return true;
}

void SnapshotSender::mark_unsure(const Delta& d) {
  for (const Entry& e : d.entries) {
    if (e.inherited) continue;
    if (e.present && acked_state_.has(e.entity) && acked_state_.poses[e.entity] == e.q) continue;
    if (e.entity >= unsure_.size()) unsure_.resize(std::size_t{e.entity} + 1, 0);
    unsure_[e.entity] = 1;
  }
}

bool SnapshotSender::sent_otherwise(std::uint32_t entity, const QuantisedPose& q) const {
  if (entity < unsure_.size() && unsure_[entity] != 0) return true;
  const bool mentioned = entity < mentions_.size() && mentions_[entity] != 0;
  if (!mentioned && full_pending_ == 0) return false;
  for (const Delta& d : pending_) {
    if (!d.full && !mentioned) continue;
    const auto it = std::lower_bound(d.entries.begin(), d.entries.end(), entity,
                                     [](const Entry& e, std::uint32_t v) { return e.entity < v; });
    if (it != d.entries.end() && it->entity == entity && !it->inherited &&
        (!it->present || it->q != q)) {
      return true;
    }
  }
  return false;
}

void SnapshotSender::add_entries(const Delta& d, int sign) {
  if (d.full) {
    full_pending_ = sign > 0 ? full_pending_ + 1 : full_pending_ - 1;
    return;
  }
  for (const Entry& e : d.entries) {
    if (e.entity >= mentions_.size()) mentions_.resize(std::size_t{e.entity} + 1, 0);
    mentions_[e.entity] = static_cast<std::uint16_t>(mentions_[e.entity] + sign);
  }
}

bool SnapshotSender::acknowledge(std::uint32_t tick) {
  if (tick <= acked_) return false;
  const auto it = std::lower_bound(pending_.begin(), pending_.end(), tick,
                                   [](const Delta& d, std::uint32_t t) { return d.tick < t; });
  if (it == pending_.end() || it->tick != tick) return false;
  rebase(*it);
  acked_ = tick;
  if (cfg_.repeat_baseline) {
    // What older ticks sent and the acknowledged state does not hold, the client may still show
    // (a part of a tick that never completed, or one whose ack was lost), and so what the state
    // acknowledged before held where this tick inherited an older value from its own baseline:
    // unsure until a tick it acknowledges sets it. What this tick set is as of it, newer.
    if (it->full) {
      std::fill(unsure_.begin(), unsure_.end(), std::uint8_t{0});
    } else {
      for (auto d = pending_.begin(); d != it; ++d) mark_unsure(*d);
      for (std::size_t k = 0; k < it->entries.size(); ++k) {
        const Entry& e = it->entries[k];
        if (e.entity >= unsure_.size()) unsure_.resize(std::size_t{e.entity} + 1, 0);
        if (!e.inherited) {
          unsure_[e.entity] = 0;
        } else if (const Entry& was = undo_[k]; e.present && (!was.present || was.q != e.q)) {
          unsure_[e.entity] = 1;  // undo_: what the previous acknowledged state held (rebase)
        }
      }
    }
  }
  // Ticks up to the acknowledged one will never be a baseline again.
  const auto end = it + 1;
  for (auto d = pending_.begin(); d != end; ++d) {
    add_entries(*d, -1);
    spare_.push_back(std::move(*d));
  }
  pending_.erase(pending_.begin(), end);
  return true;
}

void SnapshotSender::rebase(Delta& acked) {
  add_entries(acked, -1);
  if (acked.full) {
    // Rare (no baseline, or it fell out of the window): later ticks are diffed in full.
    std::vector<TickState> later;
    for (Delta& d : pending_) {
      if (d.tick > acked.tick && !d.full) materialise(d, later.emplace_back());
    }
    materialise(acked, acked_state_);
    std::size_t k = 0;
    for (Delta& d : pending_) {
      if (d.tick <= acked.tick || d.full) continue;
      const TickState& target = later[k++];
      add_entries(d, -1);
      // The entities the tick itself sent (the rest it inherited from its baseline).
      set_by_.clear();
      for (const Entry& e : d.entries) {
        if (!e.inherited) set_by_.push_back(e.entity);
      }
      d.entries.clear();
      const std::size_t n = std::max(target.present.size(), acked_state_.present.size());
      for (std::uint32_t e = 0; e < n; ++e) {
        const bool want = target.has(e), have = acked_state_.has(e);
        if (want != have || (want && target.poses[e] != acked_state_.poses[e])) {
          d.entries.push_back({.entity = e,
                               .present = static_cast<std::uint8_t>(want),
                               .inherited = static_cast<std::uint8_t>(
                                   !std::binary_search(set_by_.begin(), set_by_.end(), e)),
                               .q = want ? target.poses[e] : QuantisedPose{}});
        }
      }
      add_entries(d, +1);
    }
    add_entries(acked, +1);  // balanced by acknowledge()'s removal
    return;
  }
  // The acknowledged state takes the tick's entries; what it held before (undo_) is what a later
  // tick that does not list an entity still has for it.
  undo_.clear();
  for (const Entry& e : acked.entries) {
    const bool had = acked_state_.has(e.entity);
    undo_.push_back({.entity = e.entity,
                     .present = static_cast<std::uint8_t>(had),
                     .inherited = 1,
                     .q = had ? acked_state_.poses[e.entity] : QuantisedPose{}});
    if (e.present) {
      acked_state_.set(e.entity, e.q);
    } else {
      acked_state_.erase(e.entity);
    }
  }
  acked_state_.tick = acked.tick;
  acked_state_.server_time_us = acked.server_time_us;
  acked_state_.removed = acked.removed;
  for (Delta& d : pending_) {
    if (d.tick <= acked.tick || d.full) continue;
    merged_.clear();
    std::size_t i = 0, j = 0;
    while (i < d.entries.size() || j < undo_.size()) {
      if (j == undo_.size() || (i < d.entries.size() && d.entries[i].entity < undo_[j].entity)) {
        merged_.push_back(d.entries[i++]);
      } else if (i == d.entries.size() || undo_[j].entity < d.entries[i].entity) {
        // Only the entries the merge adds change the mentions (not the whole delta, twice).
        const std::uint32_t e = undo_[j].entity;
        if (e >= mentions_.size()) mentions_.resize(std::size_t{e} + 1, 0);
        ++mentions_[e];
        merged_.push_back(undo_[j++]);
      } else {
        merged_.push_back(d.entries[i++]);
        ++j;
      }
    }
    std::swap(d.entries, merged_);
  }
  add_entries(acked, +1);  // balanced by acknowledge()'s removal
}

void SnapshotSender::reset() {
  acked_ = 0;
  acked_state_ = TickState{};
  for (Delta& d : pending_) spare_.push_back(std::move(d));
  pending_.clear();
  mentions_.clear();
  unsure_.clear();
  full_pending_ = 0;
}

void SnapshotSender::drop_pending(std::uint32_t newest) {
  // Ticks that fell out of the history window can no longer be acknowledged.
  std::size_t n = 0;
  while (n < pending_.size() && newest - pending_[n].tick >= cfg_.history_ticks &&
         pending_[n].tick != newest) {
    ++n;
  }
  for (std::size_t k = 0; k < n; ++k) {
    if (cfg_.repeat_baseline) mark_unsure(pending_[k]);
    add_entries(pending_[k], -1);
    spare_.push_back(std::move(pending_[k]));
  }
  pending_.erase(pending_.begin(), pending_.begin() + static_cast<std::ptrdiff_t>(n));
  if (spare_.size() > 8) spare_.resize(8);
}

std::vector<EntityCode> quantise_all(const PoseCodecConfig& cfg,
                                     std::span<const EntityPose> poses) {
  std::vector<EntityCode> out;
  out.reserve(poses.size());
  for (const auto& ep : poses) out.push_back({ep.entity, quantise(cfg, ep.pose)});
  return out;
}

Result<std::vector<std::vector<std::uint8_t>>> SnapshotSender::encode(
    std::uint32_t tick, std::uint64_t server_time_us, std::span<const EntityPose> current,
    std::size_t max_part_bytes, const SnapshotLimits& limits) {
  const auto codes = quantise_all(cfg_.codec, current);
  return encode(tick, server_time_us, std::span<const EntityCode>(codes), max_part_bytes, limits);
}

Result<std::vector<std::vector<std::uint8_t>>> SnapshotSender::encode(
    std::uint32_t tick, std::uint64_t server_time_us, std::span<const EntityCode> current,
    std::size_t max_part_bytes, const SnapshotLimits& limits,
    std::span<const std::uint32_t> removed) {
  if (tick == 0) return fail("snapshot: tick 0 is reserved (\"no baseline\"); start at 1");
  if (tick <= last_tick_) {
    return fail("snapshot: tick " + std::to_string(tick) + " is not after the last one (" +
                std::to_string(last_tick_) + ")");
  }
  if (max_part_bytes < snapshot_envelope_bytes(64)) {
    return fail("snapshot: max_part_bytes " + std::to_string(max_part_bytes) +
                " is too small; at least " + std::to_string(snapshot_envelope_bytes(64)));
  }
  if (auto ok = cfg_.codec.validate(); !ok) return std::unexpected(ok.error());
  if (removed.size() > kMaxRemovedPerTick) {
    return fail("snapshot: " + std::to_string(removed.size()) + " removed entities; at most " +
                std::to_string(kMaxRemovedPerTick) + " per tick");
  }
  for (std::size_t i = 0; i < removed.size(); ++i) {
    if (removed[i] >= cfg_.max_entities || (i > 0 && removed[i] <= removed[i - 1])) {
      return fail("snapshot: removed entity " + std::to_string(removed[i]) +
                  " is out of range or not in ascending order");
    }
  }
  // A list's bytes in the envelope: its vector (length word + entries), vtable slot and offset.
  const auto list_bytes = [](std::size_t n) { return n == 0 ? std::size_t{0} : 4 * n + 16; };
  const std::size_t removed_bytes = list_bytes(removed.size());
  if (max_part_bytes < snapshot_envelope_bytes(64, removed.size())) {
    return fail("snapshot: max_part_bytes " + std::to_string(max_part_bytes) +
                " is too small for " + std::to_string(removed.size()) + " removed entities");
  }

  // Baseline: the acknowledged tick, if still held and inside the window.
  const TickState* base = full_at(tick) ? nullptr : &acked_state_;
  const std::uint32_t baseline_tick = base ? acked_ : 0;

  // Changed entities, in the caller's (priority) order, within the budget.
  std::vector<Change>& changes = changes_;  // kept across calls, as seen_
  changes.clear();
  // Snapshot.repeated goes in part 0, beside `removed`: as many as fit it and the per-part limit.
  const std::size_t part0_room =
      max_part_bytes - snapshot_envelope_bytes(64, removed.size());  // >= 0: checked above
  const std::size_t repeat_cap =
      base == nullptr ? 0
                      : std::min(kMaxRepeatedPerPart, part0_room > 16 ? (part0_room - 16) / 4 : 0);
  std::size_t repeats = 0;
  // Kept across calls, stamped with the call (no allocation, nor a clearing pass, per tick).
  std::vector<std::uint32_t>& seen = seen_;
  if (++seen_stamp_ == 0) {
    std::fill(seen.begin(), seen.end(), 0u);
    seen_stamp_ = 1;
  }
  for (const auto& ep : current) {
    if (ep.entity >= cfg_.max_entities) {
      return fail("snapshot: entity " + std::to_string(ep.entity) + " is past the limit of " +
                  std::to_string(cfg_.max_entities));
    }
    if (ep.entity >= seen.size()) seen.resize(std::size_t{ep.entity} + 1, 0);
    if (seen[ep.entity] == seen_stamp_) {
      return fail("snapshot: entity " + std::to_string(ep.entity) + " is listed twice");
    }
    seen[ep.entity] = seen_stamp_;
    if (std::binary_search(removed.begin(), removed.end(), ep.entity)) {
      return fail("snapshot: entity " + std::to_string(ep.entity) + " is both sent and removed");
    }
    const QuantisedPose& q = ep.code;
    if (base != nullptr && base->has(ep.entity) && base->poses[ep.entity] == q) {
      // Back at its baseline pose, which the delta form cannot say: Snapshot.repeated does.
      if (cfg_.repeat_baseline && repeats < repeat_cap && sent_otherwise(ep.entity, q)) {
        changes.push_back({ep.entity, q, true});
        ++repeats;
      }
      continue;
    }
    changes.push_back({ep.entity, q, false});
  }

  const std::size_t part_overhead = snapshot_envelope_bytes(0);
  const std::size_t part_data_bits = (max_part_bytes - part_overhead) * 8;
  std::size_t selected = std::min(changes.size(), limits.max_bodies);
  if (limits.max_bytes != std::numeric_limits<std::size_t>::max()) {
    // Bound the bytes before packing: a part wastes at most one record's worth of space, so
    // parts <= bits / (capacity - largest record) rounded up.
    BitWriter& scratch = scratch_;
    const std::size_t largest_record = 41 + 224;  // the longest index code + an exact pose
    const std::size_t usable = part_data_bits - std::min(part_data_bits / 2, largest_record);
    std::size_t bits = 0, listed = 0;
    std::size_t n = 0;
    for (; n < selected; ++n) {
      const bool repeat = changes[n].repeat;
      const std::size_t b =
          repeat ? 0
                 : record_bits_bound(cfg_.codec, changes[n].entity, base, changes[n].q, scratch);
      const std::size_t parts = std::max<std::size_t>(1, (bits + b + usable - 1) / usable);
      if ((bits + b + 7) / 8 + parts * (part_overhead + 1) + removed_bytes +
              list_bytes(listed + (repeat ? 1 : 0)) >
          limits.max_bytes) {
        break;
      }
      bits += b;
      listed += repeat ? 1 : 0;
    }
    selected = n;
  }
  std::sort(changes.begin(), changes.begin() + static_cast<std::ptrdiff_t>(selected),
            [](const Change& a, const Change& b) { return a.entity < b.entity; });

  // What the client will hold once every part arrives: the baseline plus what is sent now.
  Delta next;
  if (!spare_.empty()) {
    next = std::move(spare_.back());
    spare_.pop_back();
  }
  next.tick = tick;
  next.server_time_us = server_time_us;
  next.full = base == nullptr;
  next.removed.assign(removed.begin(), removed.end());
  next.entries.clear();
  last_sent_.clear();
  repeated_.clear();
  std::size_t r = 0;
  for (std::size_t i = 0; i < selected; ++i) {
    for (; r < removed.size() && removed[r] < changes[i].entity; ++r) {
      next.entries.push_back({.entity = removed[r], .present = 0});
    }
    next.entries.push_back({.entity = changes[i].entity, .present = 1, .q = changes[i].q});
    last_sent_.push_back(changes[i].entity);
    if (changes[i].repeat) repeated_.push_back(changes[i].entity);
  }
  for (; r < removed.size(); ++r) next.entries.push_back({.entity = removed[r], .present = 0});
  last_removed_.assign(removed.begin(), removed.end());

  // Records into parts, each part restarting the index chain so that it decodes on its own.
  struct PartBits {
    std::vector<std::uint8_t> data;
    std::uint32_t bodies = 0;
  };
  std::vector<PartBits> parts;
  BitWriter w;
  std::uint32_t bodies = 0;
  std::int64_t prev = -1;
  std::size_t data_bits = 0;
  const std::size_t part0_lists = removed_bytes + list_bytes(repeated_.size());
  const std::size_t part0_data_bits = part_data_bits - std::min(part_data_bits, part0_lists * 8);
  for (std::size_t i = 0; i < selected; ++i) {
    if (changes[i].repeat) continue;
    const std::size_t mark = w.bit_count();
    write_record(w, cfg_.codec, prev, changes[i].entity, base, changes[i].q);
    const std::size_t capacity = parts.empty() ? part0_data_bits : part_data_bits;
    if (w.bit_count() > capacity && bodies > 0) {
      w.truncate(mark);
      data_bits += w.bit_count();
      parts.push_back({w.take(), bodies});
      w.clear();
      bodies = 0;
      prev = -1;
      write_record(w, cfg_.codec, prev, changes[i].entity, base, changes[i].q);
    }
    ++bodies;
    prev = changes[i].entity;
  }
  data_bits += w.bit_count();
  parts.push_back({w.take(), bodies});
  if (parts.size() > 0xffff) return fail("snapshot: more than 65535 parts");

  std::vector<std::vector<std::uint8_t>> out;
  out.reserve(parts.size());
  std::size_t bytes = 0;
  for (std::size_t i = 0; i < parts.size(); ++i) {
    out.push_back(build_snapshot({.tick = tick,
                                  .baseline_tick = baseline_tick,
                                  .server_time_us = server_time_us,
                                  .part = static_cast<std::uint16_t>(i),
                                  .part_count = static_cast<std::uint16_t>(parts.size()),
                                  .body_count = parts[i].bodies,
                                  .data = parts[i].data,
                                  .removed = i == 0 ? removed : std::span<const std::uint32_t>(),
                                  .time_dilation = time_dilation_,
                                  .repeated = i == 0 ? std::span<const std::uint32_t>(repeated_)
                                                     : std::span<const std::uint32_t>()}));
    bytes += out.back().size();
  }

  add_entries(next, +1);
  pending_.push_back(std::move(next));
  last_tick_ = tick;
  drop_pending(tick);
  stats_ = EncodeStats{.tick = tick,
                       .baseline_tick = baseline_tick,
                       .changed = changes.size() - repeats,
                       .sent = selected - repeated_.size(),
                       .deferred = changes.size() - repeats - (selected - repeated_.size()),
                       .removed = removed.size(),
                       .repeated = repeated_.size(),
                       .parts = out.size(),
                       .bytes = bytes,
                       .data_bits = data_bits};
  return out;
}

// ---- Receiver ---------------------------------------------------------------------------------

const char* part_status_name(PartStatus s) {
  switch (s) {
    case PartStatus::Applied:
      return "applied";
    case PartStatus::Completed:
      return "completed";
    case PartStatus::Duplicate:
      return "duplicate";
    case PartStatus::Stale:
      return "stale";
    case PartStatus::NoBaseline:
      return "no baseline";
    case PartStatus::Malformed:
      return "malformed";
  }
  return "unknown";
}

SnapshotReceiver::SnapshotReceiver(ReceiverConfig cfg) : cfg_(cfg) {}

PartStatus SnapshotReceiver::malformed(std::string why) {
  ++stats_.malformed;
  last_error_ = std::move(why);
  return PartStatus::Malformed;
}

PartStatus SnapshotReceiver::apply_envelope(std::span<const std::uint8_t> envelope) {
  auto env = open_message(envelope, kMaxFrameBytes);
  if (!env) return malformed(env.error().message);
  const auto* s = (*env)->message_as_Snapshot();
  if (s == nullptr) return malformed("not a Snapshot: " + message_name((*env)->message_type()));
  return apply(*s);
}

const TickState* SnapshotReceiver::state(std::uint32_t tick) const {
  const auto it = complete_.find(tick);
  return it == complete_.end() ? nullptr : &it->second;
}

std::optional<std::uint32_t> SnapshotReceiver::latest_complete_tick() const {
  return latest_complete_;
}

std::optional<QuantisedPose> SnapshotReceiver::quantised_pose(std::uint32_t e) const {
  if (e >= current_tick_.size() || current_tick_[e] == 0 || !current_present_[e]) {
    return std::nullopt;
  }
  return current_[e];
}

std::optional<Pose> SnapshotReceiver::pose(std::uint32_t e) const {
  const auto q = quantised_pose(e);
  if (!q) return std::nullopt;
  return dequantise(cfg_.codec, *q);
}

void SnapshotReceiver::update_current(std::uint32_t tick, std::uint32_t e, const QuantisedPose& q) {
  if (e >= current_.size()) {
    current_.resize(std::size_t{e} + 1);
    current_tick_.resize(std::size_t{e} + 1, 0);
    current_present_.resize(std::size_t{e} + 1, 0);
  }
  if (tick >= current_tick_[e]) {
    current_[e] = q;
    current_tick_[e] = tick;
    current_present_[e] = 1;
  }
}

void SnapshotReceiver::remove_current(std::uint32_t tick, std::uint32_t e) {
  if (e >= current_.size()) return;  // never known
  if (tick >= current_tick_[e]) {
    current_tick_[e] = tick;
    current_present_[e] = 0;
  }
}

void SnapshotReceiver::complete(std::uint32_t tick) {
  auto node = pending_.extract(tick);
  TickState& st = complete_[tick] = std::move(node.mapped().state);
  latest_complete_ = tick;
  ++stats_.completed;
  // As of: every value the tick set went into current_ as its part came; an inherited one is as
  // of an older tick, whose part did, so there is nothing newer to take. Otherwise (an older
  // server, whose ticks cannot say a pose is back at the baseline's) the whole state is newest.
  if (!cfg_.as_of) {
    for (std::uint32_t e = 0; e < st.present.size(); ++e) {
      if (st.present[e]) update_current(tick, e, st.poses[e]);
    }
    for (std::uint32_t e : st.removed) remove_current(tick, e);
  }
  // Older incomplete ticks can no longer matter; old complete ones fall out of the window.
  while (!pending_.empty() && pending_.begin()->first < tick) {
    pending_.erase(pending_.begin());
    ++stats_.evicted;
  }
  while (!complete_.empty() && tick - complete_.begin()->first >= cfg_.history_ticks) {
    complete_.erase(complete_.begin());
  }
}

PartStatus SnapshotReceiver::apply(const proto::Snapshot& part) {
  if (auto ok = check_snapshot(part); !ok) return malformed(ok.error().message);
  const std::uint32_t tick = part.tick();
  newest_seen_ = std::max(newest_seen_, tick);
  if (complete_.contains(tick)) {
    ++stats_.duplicate;
    return PartStatus::Duplicate;
  }
  if (latest_complete_ && tick < *latest_complete_) {
    ++stats_.stale;
    return PartStatus::Stale;
  }

  auto it = pending_.find(tick);
  const TickState* base = nullptr;
  if (it != pending_.end()) {
    Pending& p = it->second;
    if (p.baseline_tick != part.baseline_tick() || p.part_count != part.part_count()) {
      return malformed("Snapshot: part " + std::to_string(part.part()) + " of tick " +
                       std::to_string(tick) + " disagrees with its siblings on baseline_tick or " +
                       "part_count");
    }
    if (p.received[part.part()]) {
      ++stats_.duplicate;
      return PartStatus::Duplicate;
    }
  }
  if (part.baseline_tick() != 0) {
    base = state(part.baseline_tick());
    if (base == nullptr) {
      ++stats_.no_baseline;
      return PartStatus::NoBaseline;
    }
  }

  std::vector<std::pair<std::uint32_t, QuantisedPose>> records;
  if (auto ok = decode_part(cfg_.codec, part, base, cfg_.max_entities, records); !ok) {
    return malformed(ok.error().message);
  }
  const auto* removed = part.removed();
  if (removed != nullptr) {
    for (std::uint32_t e : *removed) {
      if (e >= cfg_.max_entities) {
        return malformed("Snapshot.removed names entity " + std::to_string(e) +
                         ", past the limit of " + std::to_string(cfg_.max_entities));
      }
    }
  }
  // Snapshot.repeated (ascending: check_snapshot): only an as-of receiver reads it.
  const auto* repeated = cfg_.as_of ? part.repeated() : nullptr;
  if (repeated != nullptr) {
    std::size_t k = 0;
    for (std::uint32_t e : *repeated) {
      if (base == nullptr || !base->has(e)) {
        return malformed("Snapshot.repeated names entity " + std::to_string(e) +
                         ", which its baseline tick " + std::to_string(part.baseline_tick()) +
                         " does not hold");
      }
      while (k < records.size() && records[k].first < e) ++k;
      if ((k < records.size() && records[k].first == e) ||
          (removed != nullptr && std::binary_search(removed->begin(), removed->end(), e))) {
        return malformed("Snapshot.repeated names entity " + std::to_string(e) +
                         ", which the same part also sends or removes");
      }
    }
  }

  if (it == pending_.end()) {
    if (pending_.size() >= cfg_.max_pending_ticks) {
      if (tick < pending_.begin()->first) {
        ++stats_.stale;
        return PartStatus::Stale;
      }
      pending_.erase(pending_.begin());
      ++stats_.evicted;
    }
    Pending p;
    p.state = base ? *base : TickState{};
    p.state.removed.clear();
    p.state.set_by_tick.clear();
    p.state.tick = tick;
    p.state.server_time_us = part.server_time_us();
    p.baseline_tick = part.baseline_tick();
    p.part_count = part.part_count();
    p.received.assign(part.part_count(), 0);
    it = pending_.emplace(tick, std::move(p)).first;
  }
  Pending& p = it->second;
  if (removed != nullptr) {
    for (std::uint32_t e : *removed) {
      p.state.erase(e);
      p.state.removed.push_back(e);
      remove_current(tick, e);
    }
  }
  for (const auto& [e, q] : records) {
    p.state.set(e, q);
    p.state.set_by_tick.push_back(e);
    update_current(tick, e, q);
  }
  if (repeated != nullptr) {
    for (std::uint32_t e : *repeated) {
      if (!p.state.has(e)) continue;  // another part of the tick removed it
      p.state.set_by_tick.push_back(e);
      update_current(tick, e, p.state.poses[e]);
    }
  }
  p.received[part.part()] = 1;
  ++p.received_count;
  ++stats_.applied;
  if (p.received_count == p.part_count) {
    complete(tick);
    return PartStatus::Completed;
  }
  return PartStatus::Applied;
}

}  // namespace vw::net
