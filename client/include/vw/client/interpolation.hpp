#pragma once
// The client's jitter buffer: timestamped snapshots of entity poses in, the pose of every entity
// at the render time out. Pure: every time is passed in (microseconds), no clocks.
//
//   vw::client::InterpolationBuffer buf({.tick_us = 16'667});
//   // on each complete snapshot tick (the entities whose pose changed, or all of them):
//   buf.push(tick, server_time_us, changed, local_now_us);
//   // each frame; the offset server - local is what the network layer measured by ping/pong:
//   const auto t = buf.render_time(vw::client::server_time_from_local(local_now_us, offset_us));
//   for (const auto& [entity, pose] : buf.sample(t)) draw(entity, pose);
//
// Between the two snapshots that bracket the render time: slerp on the shorter arc and linear
// position. After the newest snapshot: extrapolation with the linear and angular velocity of
// its last two snapshots, for at most max_extrapolation_us, then the pose is held. An entity
// absent from a snapshot has not changed since the previous one (deltas carry only changes).

#include <cstddef>
#include <cstdint>
#include <optional>
#include <span>
#include <vector>

#include "vw/geometry/pose.hpp"

namespace vw::client {

using EntityId = std::uint32_t;  // the protocol's dense entity index

struct EntityPose {
  EntityId entity = 0;
  Pose pose;
};

// Server time estimated from the local clock and the offset the network layer measured.
inline std::int64_t server_time_from_local(std::int64_t local_us, std::int64_t offset_us) {
  return local_us + offset_us;
}

struct InterpolationConfig {
  std::int64_t tick_us = 16'667;  // the server's tick interval
  // With no jitter the render time is base_delay_ticks ticks + margin behind the server.
  double base_delay_ticks = 2.0;
  std::int64_t margin_us = 3'000;
  // Adaptive part: delay = base + jitter_factor * jitter, jitter an EWMA of |inter-arrival
  // deviation| with gain jitter_gain (RFC 3550 uses 1/16); clamped to [min, max].
  double jitter_factor = 3.0;
  double jitter_gain = 1.0 / 16.0;
  double min_delay_ticks = 1.0;
  std::int64_t max_delay_us = 250'000;
  // The delay moves towards its target at these rates (per unit of server time), so the render
  // clock slows to half speed when the delay grows and runs 5% fast when it shrinks: it never
  // jumps and never runs backwards.
  double delay_grow_rate = 0.5;
  double delay_shrink_rate = 0.05;
  std::int64_t max_extrapolation_us = 100'000;
  std::size_t max_samples_per_entity = 32;  // bound even if sample() is never called
  EntityId max_entities = 1u << 20;         // larger ids are ignored (and counted)
};

enum class SampleKind : std::uint8_t { Interpolated, Extrapolated, Held };

struct SampleStats {
  std::size_t interpolated = 0;
  std::size_t extrapolated = 0;  // within max_extrapolation_us after the newest snapshot
  std::size_t held = 0;          // before the first sample, unchanged since, or past the cap
};

class InterpolationBuffer {
 public:
  explicit InterpolationBuffer(const InterpolationConfig& config = {});

  // One complete snapshot tick. Ticks and server times must increase: an older or duplicate
  // snapshot (reordered or repeated datagrams) is ignored and false returned.
  bool push(std::uint32_t tick, std::int64_t server_time_us, std::span<const EntityPose> changed,
            std::int64_t arrival_local_us);
  // Takes over another buffer's delay and jitter (a session following a Redirect continues the
  // shown one's render clock, so the switch moves nothing in time).
  void continue_delay(const InterpolationBuffer& from);
  // The entity is gone (despawned): forget it.
  void erase(EntityId entity);
  void clear();

  // Once a frame: server_now - delay, with the delay eased towards its target.
  std::int64_t render_time(std::int64_t server_now_us);
  // Every known entity's pose at render_time, in ascending entity order. Drops samples older
  // than needed, so render times should not decrease. The view is valid until the next call.
  const std::vector<EntityPose>& sample(std::int64_t render_time_us);
  // One entity, without dropping anything.
  std::optional<Pose> pose_at(EntityId entity, std::int64_t render_time_us,
                              SampleKind* kind = nullptr) const;

  std::int64_t delay_us() const { return static_cast<std::int64_t>(delay_us_); }
  std::int64_t target_delay_us() const;
  double jitter_us() const { return jitter_us_; }
  const SampleStats& last_stats() const { return stats_; }
  std::optional<std::uint32_t> newest_tick() const;
  std::optional<std::int64_t> newest_server_time_us() const;
  std::size_t entity_count() const { return entities_.size(); }
  std::size_t stored_samples() const;  // for tests of the memory bound
  std::size_t rejected_snapshots() const { return rejected_; }
  std::size_t ignored_entities() const { return ignored_; }

 private:
  struct Sample {
    std::int64_t time_us;
    Pose pose;
  };
  struct Track {
    std::vector<Sample> samples;  // increasing time; never empty while present
    bool present = false;
  };

  Pose evaluate(const Track& track, std::int64_t t, SampleKind& kind) const;

  InterpolationConfig config_;
  std::vector<Track> tracks_;       // indexed by entity
  std::vector<EntityId> entities_;  // present ones
  bool entities_sorted_ = true;
  std::vector<EntityPose> out_;
  SampleStats stats_;

  bool have_snapshot_ = false;
  std::uint32_t newest_tick_ = 0;
  std::int64_t newest_time_us_ = 0;
  std::int64_t last_arrival_us_ = 0;
  double jitter_us_ = 0;
  double delay_us_ = 0;
  bool clock_started_ = false;
  std::int64_t last_server_now_us_ = 0;
  std::size_t rejected_ = 0;
  std::size_t ignored_ = 0;
};

}  // namespace vw::client
