#pragma once
// Snapshots: per-client delta compression of quantised poses against the newest snapshot the
// client acknowledged. Pure: ticks and times are passed in. docs/PROTOCOL.md, "Snapshots".
//
// Entities are dense u32 indices (CatalogueEntry.entity), < max_entities. A part of a snapshot
// is one Snapshot envelope: a delta against baseline_tick (0: against nothing, a full
// snapshot), carrying only entities whose quantised pose differs from the baseline, in
// ascending index order. Every part decodes on its own; the tick is complete when all
// part_count parts arrived, and only then may the client Ack it.
//
//   // server, per client, per tick (ticks start at 1 and increase; 0 means "none")
//   vw::net::SnapshotSender sender({.codec = codec});
//   auto parts = sender.encode(tick, now_us, poses, vw::net::kMaxDatagramPayload);
//   for (auto& p : *parts) send(seal(key, ServerToClient, id, seq++, p));   // or frame(p)
//   on Ack / Input.ack_tick:  sender.acknowledge(tick);
//   // client (.as_of = Welcome.snapshot_as_of, with SenderConfig::repeat_baseline on the server)
//   vw::net::SnapshotReceiver receiver({.codec = codec_from(welcome), .as_of = as_of});
//   receiver.apply(*env->message_as_Snapshot());
//   if (auto t = receiver.latest_complete_tick()) send(build_ack(*t));
//   auto pose = receiver.pose(entity);   // the newest pose known for the entity

#include <cstddef>
#include <cstdint>
#include <limits>
#include <map>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include "vw/geometry/pose.hpp"
#include "vw/geometry/types.hpp"
#include "vw/net/datagram.hpp"
#include "vw/net/frames.hpp"
#include "vw/net/pose_codec.hpp"
#include "vw/schema/vw_generated.h"

namespace vw::net {

struct EntityPose {
  std::uint32_t entity = 0;
  Pose pose{};
};

// An entity's pose already quantised: quantise once per tick, encode for every client.
struct EntityCode {
  std::uint32_t entity = 0;
  QuantisedPose code{};
};
std::vector<EntityCode> quantise_all(const PoseCodecConfig& cfg, std::span<const EntityPose> poses);

// What one client holds for one tick: a quantised pose per entity it has been sent.
struct TickState {
  std::uint32_t tick = 0;
  std::uint64_t server_time_us = 0;
  std::vector<QuantisedPose> poses{};  // indexed by entity; meaningful where present[e]
  std::vector<std::uint8_t> present{};
  std::size_t count = 0;                 // entities present
  std::vector<std::uint32_t> removed{};  // entities this tick removed (Snapshot.removed)
  // The entities whose value is as of this tick: set by its records or Snapshot.repeated (the
  // receiver fills it; every other value is as of an older tick, inherited from the baseline).
  std::vector<std::uint32_t> set_by_tick{};

  bool has(std::uint32_t e) const { return e < present.size() && present[e] != 0; }
  void set(std::uint32_t e, const QuantisedPose& q);
  void erase(std::uint32_t e);
  bool operator==(const TickState& o) const;  // same entities with the same poses (not removed)
};

// The budget knob: at most this much per tick for this client. Entities are considered in the
// order of `current` (so the caller's order is the priority); those over the budget keep their
// baseline value on the client and go out in a later tick. At least one part is always sent.
struct SnapshotLimits {
  std::size_t max_bodies = std::numeric_limits<std::size_t>::max();
  std::size_t max_bytes = std::numeric_limits<std::size_t>::max();  // sum of part envelopes
};

struct SenderConfig {
  PoseCodecConfig codec{};
  std::uint32_t history_ticks = 64;  // baselines older than tick - history_ticks: full snapshot
  std::uint32_t max_entities = kMaxEntities;
  // List Snapshot.repeated (Welcome.snapshot_as_of): an entity back at its baseline pose while a
  // pending (sent, unacknowledged) tick gave it another is told so. Off: as servers before it.
  bool repeat_baseline = false;
};

struct EncodeStats {
  std::uint32_t tick = 0;
  std::uint32_t baseline_tick = 0;  // 0: full
  std::size_t changed = 0;          // entities differing from the baseline
  std::size_t sent = 0;             // of those, within the budget
  std::size_t deferred = 0;         // changed - sent
  std::size_t removed = 0;          // entities in Snapshot.removed
  std::size_t repeated = 0;         // entities in Snapshot.repeated (not counted in sent)
  std::size_t parts = 0;
  std::size_t bytes = 0;      // envelope bytes of all parts
  std::size_t data_bits = 0;  // pose records only
};

class SnapshotSender {
 public:
  explicit SnapshotSender(SenderConfig cfg = {});

  // The parts of this tick's snapshot, each an Envelope of at most max_part_bytes (>= 128).
  // `current`: the poses this client may see, any order (the order is the budget priority);
  // entities not listed keep what the client has. Errors: tick 0 or not increasing, entity
  // out of range or listed twice, max_part_bytes too small.
  Result<std::vector<std::vector<std::uint8_t>>> encode(std::uint32_t tick,
                                                        std::uint64_t server_time_us,
                                                        std::span<const EntityPose> current,
                                                        std::size_t max_part_bytes,
                                                        const SnapshotLimits& limits = {});
  // The same from poses quantised with this sender's codec (quantise_all): the server's hot
  // path, since quantising is most of the cost and is the same for every client.
  // `removed` (ascending, not in `current`, at most kMaxRemovedPerTick): entities the client
  // must forget (interest management culled them); they leave the client's state.
  Result<std::vector<std::vector<std::uint8_t>>> encode(
      std::uint32_t tick, std::uint64_t server_time_us, std::span<const EntityCode> current,
      std::size_t max_part_bytes, const SnapshotLimits& limits = {},
      std::span<const std::uint32_t> removed = {});
  // The client has every part of `tick` (Ack.tick or Input.ack_tick). Unknown, stale or older
  // than the newest acknowledged: ignored (returns false).
  bool acknowledge(std::uint32_t tick);
  // Forget every acknowledgement: the next encode is a full snapshot.
  void reset();
  // Snapshot.time_dilation of the following encodes (the server's time dilation factor).
  void set_time_dilation(float factor) { time_dilation_ = factor; }

  std::uint32_t acknowledged_tick() const { return acked_; }  // 0: none
  const EncodeStats& last_stats() const { return stats_; }
  // The entities the last encode() sent (records and Snapshot.repeated), ascending.
  std::span<const std::uint32_t> last_sent() const { return last_sent_; }
  // An entity is settled at `q` when the acknowledged state and every state encoded since hold
  // it with that pose: whichever of them the client acknowledges next, it has that pose, so the
  // entity need not be listed again until it changes (interest management checks many entities
  // at once). Never settled without an acknowledged baseline, nor (repeat_baseline) while the
  // client may show another pose an older tick sent it: it waits to be repeated.
  bool settled(std::uint32_t entity, const QuantisedPose& q) const;
  // The next encode() at `tick` has no baseline (none acknowledged, or too old): a full snapshot.
  bool full_at(std::uint32_t tick) const {
    return acked_ == 0 || tick - acked_ > cfg_.history_ticks;
  }
  // What the client will hold for `tick` once it has every part (tests, debugging); empty for a
  // tick neither acknowledged nor pending.
  std::optional<TickState> state(std::uint32_t tick) const;
  // The entities the last encode() removed, ascending.
  std::span<const std::uint32_t> last_removed() const { return last_removed_; }
  const SenderConfig& config() const { return cfg_; }

 private:
  // The history is the acknowledged state, materialised once, and per tick encoded since only
  // what it changed: each client's cost per tick follows what it is sent, not the world's size.
  struct Entry {
    std::uint32_t entity = 0;
    std::uint8_t present = 0;  // 0: the tick removed it (or, after a rebase, the client lacks it)
    // 1: not sent in this tick, the value its baseline held, written in by a rebase (so the
    // client cannot show it as of this tick).
    std::uint8_t inherited = 0;
    QuantisedPose q{};
  };
  struct Delta {
    std::uint32_t tick = 0;
    std::uint64_t server_time_us = 0;
    bool full = false;           // the state is `entries` alone (no baseline)
    std::vector<Entry> entries;  // ascending entity; otherwise the acknowledged state's value
    std::vector<std::uint32_t> removed;
  };
  const Delta* pending(std::uint32_t tick) const;
  // Some pending tick sent `entity` another value than `q` (or removed it): a client may show
  // that one, so a return to the baseline's `q` must be told (Snapshot.repeated).
  bool sent_otherwise(std::uint32_t entity, const QuantisedPose& q) const;
  // Marks unsure_ the entities `d` (a tick no longer pending) sent otherwise than acked_state_.
  void mark_unsure(const Delta& d);
  void materialise(const Delta& d, TickState& out) const;
  void add_entries(const Delta& d, int sign);
  void drop_pending(std::uint32_t newest);
  // The acknowledged tick became `d`'s: the state takes its entries, later ticks are re-expressed
  // against it.
  void rebase(Delta& d);
  SenderConfig cfg_;
  TickState acked_state_;                // what the client holds at acked_ (empty before any ack)
  std::vector<Delta> pending_;           // encoded after acked_, ascending tick
  std::vector<std::uint16_t> mentions_;  // per entity: the non-full pending deltas listing it
  // Per entity (repeat_baseline): a tick no longer pending sent it another value than the
  // acknowledged state's, which the client may show; cleared when an acknowledged tick sets it.
  std::vector<std::uint8_t> unsure_;
  std::size_t full_pending_ = 0;
  std::uint32_t last_tick_ = 0;
  std::uint32_t acked_ = 0;
  float time_dilation_ = 1.0f;
  EncodeStats stats_;
  std::vector<std::uint32_t> last_sent_, last_removed_, repeated_;
  std::vector<Delta> spare_;         // dropped deltas whose buffers the next encodes reuse
  std::vector<std::uint32_t> seen_;  // entity -> the encode() that listed it (seen_stamp_)
  std::uint32_t seen_stamp_ = 0;
  std::vector<Entry> undo_, merged_;
  std::vector<std::uint32_t> set_by_;  // rebase()'s scratch
  struct Change {
    std::uint32_t entity;
    QuantisedPose q;
    bool repeat;  // at its baseline pose: listed in Snapshot.repeated, not as a record
  };
  std::vector<Change> changes_;  // encode()'s scratch, kept to avoid allocation per tick
  BitWriter scratch_;
};

// Snapshot.removed holds at most this many entities per tick; more wait for the next tick.
inline constexpr std::size_t kMaxRemovedPerTick = 256;

enum class PartStatus : std::uint8_t {
  Applied,     // decoded; the tick still misses parts
  Completed,   // decoded, and the tick is now complete
  Duplicate,   // this part was already applied (or its tick is complete)
  Stale,       // older than the newest complete tick, or than the pending window
  NoBaseline,  // its baseline tick is not (or no longer) held: dropped
  Malformed,   // bad fields or records (last_error() says which)
};
const char* part_status_name(PartStatus s);

struct ReceiverStats {
  std::uint64_t applied = 0;
  std::uint64_t completed = 0;
  std::uint64_t duplicate = 0;
  std::uint64_t stale = 0;
  std::uint64_t no_baseline = 0;
  std::uint64_t malformed = 0;
  std::uint64_t evicted = 0;  // incomplete ticks pushed out of the pending window
};

struct ReceiverConfig {
  PoseCodecConfig codec{};
  std::uint32_t history_ticks = 128;  // complete ticks kept as baselines (>= the server's)
  std::uint32_t max_pending_ticks = 8;
  std::uint32_t max_entities = kMaxEntities;
  // Welcome.snapshot_as_of: each value is as of the tick that set it (a complete tick does not
  // take back a newer pose a part of a newer tick gave) and Snapshot.repeated is applied.
  // Off (older servers): a complete tick's whole state is the newest.
  bool as_of = false;
};

class SnapshotReceiver {
 public:
  explicit SnapshotReceiver(ReceiverConfig cfg = {});

  PartStatus apply(const proto::Snapshot& part);
  // open_message + apply, for tests and tools; non-Snapshot envelopes are Malformed.
  PartStatus apply_envelope(std::span<const std::uint8_t> envelope);

  // The newest tick with every part: the one to Ack.
  std::optional<std::uint32_t> latest_complete_tick() const;
  const TickState* state(std::uint32_t tick) const;  // complete ticks only
  // The newest pose known for the entity: from the newest complete tick, or from a part of a
  // newer, still incomplete tick.
  std::optional<Pose> pose(std::uint32_t entity) const;
  std::optional<QuantisedPose> quantised_pose(std::uint32_t entity) const;
  std::uint32_t newest_tick_seen() const { return newest_seen_; }

  const ReceiverStats& stats() const { return stats_; }
  const std::string& last_error() const { return last_error_; }
  const ReceiverConfig& config() const { return cfg_; }

 private:
  struct Pending {
    TickState state;
    std::uint32_t baseline_tick = 0;
    std::uint16_t part_count = 0;
    std::vector<std::uint8_t> received;
    std::uint16_t received_count = 0;
  };
  PartStatus malformed(std::string why);
  void update_current(std::uint32_t tick, std::uint32_t e, const QuantisedPose& q);
  void complete(std::uint32_t tick);

  ReceiverConfig cfg_;
  std::map<std::uint32_t, TickState> complete_;
  std::map<std::uint32_t, Pending> pending_;
  std::optional<std::uint32_t> latest_complete_;
  std::uint32_t newest_seen_ = 0;
  void remove_current(std::uint32_t tick, std::uint32_t e);

  std::vector<QuantisedPose> current_{};
  std::vector<std::uint32_t> current_tick_{};    // the as-of tick of current_; 0: unknown
  std::vector<std::uint8_t> current_present_{};  // 0: unknown or removed as of current_tick_
  ReceiverStats stats_;
  std::string last_error_{};
};

// The codec a Welcome announces; errors name the field.
Result<PoseCodecConfig> codec_from_welcome(const proto::Welcome& welcome);

// Decodes one part's records on their own (against `baseline`, or nothing when null): the
// fuzzers' and the tools' entry point. Appends (entity, pose) in wire order.
Result<void> decode_part(const PoseCodecConfig& cfg, const proto::Snapshot& part,
                         const TickState* baseline, std::uint32_t max_entities,
                         std::vector<std::pair<std::uint32_t, QuantisedPose>>& out);

}  // namespace vw::net
