#pragma once
// Interest management: what each client is sent, tick by tick. Pure (no sockets, clocks or
// threads): the server core hands in the tick's entities, the client's eye and its snapshot
// sender, and gets back the entities to send, in priority order, and those to remove.
//
// Per client and entity:
//   - relevance: an avatar (and, with cull_bodies, a body) is relevant while some ray from the
//     client's eye to a few points of its bounds, grown by `visibility_margin`, reaches it past
//     the stationary geometry. Rays are amortised: at most `rays` per tick per client, round
//     robin over the candidates, so a candidate is re-checked every few ticks. A candidate
//     seen becomes relevant at once; one not seen for `hide_after` seconds is culled
//     (hysteresis: nothing flickers) and the client is told to forget it (Snapshot.removed).
//   - dirty: its current pose differs from what the client holds (the acknowledged baseline,
//     and every snapshot sent since). Only dirty, relevant entities are listed. The index keeps,
//     once a tick for everyone, the tick each entity last changed (from the world's moved list);
//     a client keeps the tick it last found each entity settled, and an entity is a candidate
//     again only when it changed since then: nothing is pushed into every nearby client's
//     queue when something moves.
//   - priority accumulator: every tick a dirty entity gains
//        weight = (1 / (1 + distance / reference_distance)) * (1 + motion / 0.1 m)
//                 * (fov_boost inside the client's view cone) * (avatar_weight for avatars)
//     and entities go out highest first while the client's byte budget (a token bucket of
//     budget_kbps) lasts; a sent entity starts again from zero. An entity not sent for
//     1 / floor_hz seconds goes first, oldest first, so nothing starves.
//   - cells: a uniform grid (cell_size, in x and z) over the world, rebuilt each tick from the
//     entities (the changed ones are the world's moved list, quantised). A client walks the
//     entities of the cells within near_cells of its own every tick, testing each one's shared
//     last-changed tick against its own settled tick, and looks at each farther cell every
//     far_every ticks (staggered over cells and clients; what changed there waits in a queue per
//     phase), gaining far_every ticks' priority at once. So a client's cost per tick grows with
//     what is near it, and only by 1 / far_every with the rest of the world; far_every = 1
//     ranks every cell every tick (the brute-force ranking).
//   - crowds: the near walk stops once it holds a few times what the budget carries in a tick
//     (every avatar near every other) and goes on from there the next tick, round robin, each
//     candidate gaining the ticks' priority a whole walk takes: the cost per client per tick
//     follows its budget, not the crowd. A far queue larger than that is ranked in slices.

#include <cmath>
#include <cstddef>
#include <cstdint>
#include <span>
#include <vector>

#include "vw/geometry/pose.hpp"
#include "vw/geometry/types.hpp"
#include "vw/net/snapshot.hpp"

namespace vw {
class World;
}

namespace vw::server {

struct InterestConfig {
  bool enabled = true;               // false: every movable model to everyone, nearest first
  double budget_kbps = 256;          // per client, snapshots (kbit/s, 1000 bits)
  double burst_seconds = 0.1;        // the budget's bucket holds this much
  double floor_hz = 1.0;             // every relevant, changed entity at least this often
  bool cull_avatars = true;          // avatars out of sight are not sent
  bool cull_bodies = false;          // bodies out of sight are not sent either
  float visibility_margin = 0.75f;   // m: bounds grown by this, so things show before they peek
  double hide_after = 0.5;           // s without a ray reaching it before a candidate is culled
  std::size_t rays_per_tick = 4096;  // all clients together; 5 rays per candidate checked
  std::size_t min_rays_per_client = 10, max_rays_per_client = 60;
  float reference_distance = 4.0f;  // m: weight halves at this distance
  float fov_degrees = 110;          // the client's view cone (full angle)
  float fov_boost = 2.0f;
  float avatar_weight = 2.0f;
  // A snapshot's header costs ~90 bytes: with nothing to send, one goes out only this often
  // (acknowledgements, RTT and the clock still flow; the client gives up after 5 s of silence,
  // the server after 10 s without an Ack): about 2.4 kbit/s per client in a still world, UDP
  // and IP headers included. On a budget too small for a header and a few records every tick,
  // ticks are skipped until it is, but never for longer than max_silence.
  double idle_hz = 2;
  double max_silence = 0.25;     // s
  std::size_t min_payload = 48;  // bytes of records worth a header
  float cell_size = 2.5f;        // m: the interest grid's cells (x and z)
  int near_cells = 1;            // cells this close (Chebyshev, in cells) are ranked every tick
  std::uint32_t far_every = 4;   // the other cells every this many ticks (1: all every tick)
  // A bucket of more dirty entities than ranked_per_sendable times what the budget can carry
  // this tick (and than min_ranked_per_tick) is ranked in slices of that size, one a tick.
  std::size_t ranked_per_sendable = 2;
  std::size_t min_ranked_per_tick = 128;
};

// One movable model this tick, shared by every client.
struct InterestEntity {
  std::uint32_t entity = 0;  // the snapshot entity (model slot)
  Vec3 position{0.0f};
  std::uint32_t unit = 0;  // visibility unit: index into InterestTick::units
  bool changed = false;    // its quantised pose differs from the previous tick's
};

// What rays test: a sphere. An avatar's three parts share one unit (head-centred).
struct InterestUnit {
  Vec3 center{0.0f};
  float radius = 0.5f;
  std::uint64_t owner = 0;  // the client whose avatar it is; 0 for a body
  bool cullable = false;    // avatars, and bodies when cull_bodies
  std::uint32_t key = 0;    // stable across ticks (the head's or body's entity)
};

// Per-tick lookups shared by every client, so that no client walks every entity each tick.
// One build() per tick: it also keeps, across ticks, when each entity last changed.
struct InterestIndex {
  std::vector<std::uint32_t> index_of;  // entity -> index into the entities, or ~0
  std::vector<std::uint32_t> changed;   // indices of the entities that changed this tick
  std::vector<std::uint32_t> cullable;  // indices of the entities of cullable units
  // The grid, cells numbered 0..cells-1 this tick (numbers are not stable across ticks).
  struct Cell {
    std::int32_t x = 0, z = 0;
    std::uint64_t key = 0;    // cells are in ascending key order (find_cell)
    std::uint32_t phase = 0;  // a hash of (x, z): which tick of far_every it is looked at
    // Into cell_recent: its entities that changed in the last far_every ticks.
    std::uint32_t recent_begin = 0, recent_end = 0;
    // Into cell_entities: all its entities.
    std::uint32_t begin = 0, end = 0;
  };
  std::vector<Cell> cells;
  std::vector<std::uint32_t> cell_of;        // entity index -> cell
  std::vector<std::uint32_t> cell_recent;    // entity indices, grouped by cell
  std::vector<std::uint32_t> cell_entities;  // entity indices, grouped by cell
  // Parallel to cell_entities, for walks that read them in order: the entity, and the build in
  // which it last changed.
  std::vector<std::uint32_t> cell_entity, cell_changed;
  std::vector<std::uint32_t> unit_begin, unit_entities;  // unit -> its entity indices
  std::uint32_t max_unit_key = 0;                        // one past the largest unit key
  std::uint64_t unit_generation = 0;  // changes when the units' keys or owners change
  // The grid's settings, authoritative for every client ranked from this index.
  float cell_size = 2.5f;
  std::uint32_t far_every = 4;
  void build(std::span<const InterestEntity> entities, std::span<const InterestUnit> units,
             std::uint32_t max_entity, float cell_size = 2.5f, std::uint32_t far_every = 4);
  std::int32_t cell_coord(float v) const {
    return static_cast<std::int32_t>(std::floor(v / cell_size));
  }
  // The cell at (x, z) this tick, or ~0 when it holds no entity.
  std::uint32_t find_cell(std::int32_t x, std::int32_t z) const;
  // Builds so far (1 after the first): the ticks of last_changed().
  std::uint32_t build_number() const { return builds_; }
  // The build in which the entity's quantised pose last changed (0: never, or no such entity).
  std::uint32_t last_changed(std::uint32_t entity) const {
    return entity < last_changed_.size() ? last_changed_[entity] : 0;
  }

 private:
  std::vector<std::uint32_t> last_changed_;  // per entity: the build it last changed in
  std::uint32_t builds_ = 0;
  std::uint64_t units_hash_ = 0;
  std::vector<std::pair<std::uint64_t, std::uint32_t>> sort_;  // (cell key, entity index)
  std::vector<std::uint32_t> sort_scratch_;
};

struct InterestTick {
  std::uint32_t tick = 0;
  double now = 0, dt = 1.0 / 60.0;
  std::span<const InterestEntity> entities;
  std::span<const net::EntityCode> codes;  // parallel to entities
  std::span<const InterestUnit> units;
  std::uint32_t max_entity = 0;          // one past the largest entity
  std::size_t clients = 1;               // sharing rays_per_tick
  const InterestIndex* index = nullptr;  // required: built from the above (InterestIndex::build)
};

struct InterestSelection {
  std::vector<net::EntityCode> send;   // priority order
  std::vector<std::uint32_t> removed;  // ascending
  std::size_t max_bytes = 0;           // this tick's byte budget for the snapshot
  std::size_t rays = 0;                // rays traced
  std::size_t relevant = 0;            // entities not culled
  std::size_t culled = 0;              // entities culled
  std::size_t dirty = 0;               // relevant entities the client does not hold yet
  std::size_t ranked = 0;              // of those, ranked this tick (a crowd: a slice of them)
  bool skip = false;                   // send no snapshot this tick (idle, or saving up budget)
};

class ClientInterest {
 public:
  ClientInterest(const InterestConfig& config, std::uint64_t client_id);

  // This tick's choice for one client whose eye is `head`.
  void select(const InterestTick& t, const Pose& head, const net::SnapshotSender& sender,
              const World& world, std::size_t max_bytes_cap, InterestSelection& out);
  // After the sender encoded the selection: bookkeeping of what went out. `part_overhead`: the
  // bytes the transport adds to each part (a sealed datagram's header and tag, a frame's length).
  void sent(const InterestTick& t, const net::SnapshotSender& sender, std::size_t part_overhead);
  // Other bytes sent to the client that share its budget (catalogue changes): the snapshots
  // that follow fill only what is left, so its whole downstream stays within budget_kbps.
  void charge(std::size_t bytes) { tokens_ -= static_cast<double>(bytes); }

  // The client's own view (Hello.display: OpenXR angles from the view axis, radians, left and
  // down negative) for the view-cone priority; until set, a symmetric cone of fov_degrees.
  void set_view(float fov_left, float fov_right, float fov_up, float fov_down);

  // Tests and metrics.
  bool culled(std::uint32_t unit_key) const;
  double tokens() const { return tokens_; }

 private:
  bool in_view(const Pose& head, const Vec3& to) const;
  // tan of the view's half-angles: left (negative), right, down (negative), up.
  float tan_left_ = 0, tan_right_ = 0, tan_down_ = 0, tan_up_ = 0;
  struct EntityState {
    float acc = 0;
    double last_sent = -1e9;
    Vec3 sent_position{0.0f};
    std::uint8_t held = 0, removing = 0;
    std::uint32_t removed_tick = 0;
  };
  struct UnitState {
    std::uint64_t owner = 0;
    std::uint8_t known = 0;
    double last_seen = -1e9;
    std::uint64_t scanned = 0;  // the units' generation it was last present in (0: never)
  };
  void grow(std::uint32_t max_entity, std::uint32_t max_key);
  void check_visibility(const InterestTick& t, const Pose& head, const World& world,
                        InterestSelection& out);
  // A unit's relevance may have changed: its entities leave (removed) or come back (dirty).
  void update_entities_of(const InterestTick& t, std::uint32_t unit);
  // Dirty entities wait in buckets: 0 the near cells (ranked every tick), 1 + p the far cells of
  // phase p (ranked in the ticks of that phase).
  // The near cells' own queue is the walk (walk_near): bucket 0 holds far entities nearly
  // overdue.
  std::uint32_t bucket_of(const InterestTick& t, std::uint32_t index) const;
  void mark_dirty(const InterestTick& t, std::uint32_t index);
  void mark_dirty_in(std::uint32_t ent, std::uint32_t bucket);  // not dirty yet
  // Changed since this client last found it settled (or never found so).
  bool unsettled(const InterestIndex& ix, std::uint32_t ent) const {
    const std::uint32_t at = settled_at_[ent] & ~kQueued;
    return at == 0 || ix.last_changed(ent) > at;
  }
  bool queued(std::uint32_t ent) const { return (settled_at_[ent] & kQueued) != 0; }
  bool near_cell(const InterestIndex::Cell& c) const;
  // The cells within near_cells of the client's (all of them when far_every is 1), as ranges of
  // InterestIndex::cell_entities, in a fixed order.
  void find_near(const InterestIndex& ix);
  // Entities left behind unsettled in the cells the client just moved away from go to the far
  // queues (only when the client changed cells).
  void leave_cells(const InterestTick& t, std::int32_t old_x, std::int32_t old_z);

  InterestConfig cfg_;
  std::uint64_t client_ = 0;
  std::vector<EntityState> entities_;  // by entity
  // By entity: the index build in which the client last found it settled (0: not since the
  // last full snapshot or since it came back into sight), and kQueued while it waits in a bucket
  // (the near walk passes over those). One word, so that the walk reads one small array.
  static constexpr std::uint32_t kQueued = 1u << 31;
  std::vector<std::uint32_t> settled_at_;
  std::vector<std::uint32_t> walk_;  // scratch: the walk's candidates (entity indices)
  std::vector<UnitState> units_;     // by unit key
  // By unit key: not culled. Apart from the rest, so that the ranking (every candidate's unit)
  // reads a byte each from a small array, not a cache line per unit.
  std::vector<std::uint8_t> unit_relevant_;
  std::vector<std::vector<std::uint32_t>> dirty_;  // buckets of entities (bucket_of)
  std::size_t dirty_count_ = 0;
  std::vector<std::uint32_t> removing_list_;
  std::size_t cursor_ = 0;  // round robin over units
  bool seeded_ = false;
  std::uint64_t unit_generation_ = ~std::uint64_t{0};  // the index's, when last scanned
  bool unknown_left_ = true;                           // units never checked may remain
  std::size_t culled_entities_ = 0;       // entities of cullable units not relevant (metrics)
  std::int32_t cell_x_ = 0, cell_z_ = 0;  // the client's cell this tick
  bool have_cell_ = false;                // cell_x_, cell_z_ hold last tick's cell
  // The near walk: ranges of cell_entities, where it goes on next tick (an offset into the
  // ranges laid end to end), entries walked since it last went round, the ranking round it last
  // went round in, and how many rounds a whole walk took (the priority each visit gains).
  std::vector<std::pair<std::uint32_t, std::uint32_t>> near_;
  std::size_t near_cursor_ = 0, near_walked_ = 0;
  std::uint32_t near_round_ = 0, near_rounds_ = 1;
  bool near_waiting_ = false;           // the last walk left candidates (or did not go round)
  std::uint32_t phase_ = 0;             // the far bucket ranked this tick
  std::uint32_t rounds_ = 0;            // ticks ranked so far
  std::vector<std::uint32_t> flipped_;  // units whose relevance may have changed this tick
  double tokens_ = 0, last_now_ = -1, last_snapshot_ = -1e9;
  double record_bytes_ = 3;  // mean bytes of a pose record lately (how much of the ranking to sort)
  // Scratch, kept to avoid allocation per tick.
  std::vector<Vec3> targets_;
  std::vector<std::uint8_t> visible_;
  std::vector<std::uint32_t> checked_;
  struct Ranked {
    float key;
    std::uint32_t index;
  };
  std::vector<Ranked> ranked_;
};

}  // namespace vw::server
