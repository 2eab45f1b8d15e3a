#include "vw/client/interpolation.hpp"

#include <algorithm>
#include <cmath>
#include <limits>

#include "vw/geometry/quaternion.hpp"

namespace vw::client {

InterpolationBuffer::InterpolationBuffer(const InterpolationConfig& config) : config_(config) {
  delay_us_ = static_cast<double>(target_delay_us());
}

std::int64_t InterpolationBuffer::target_delay_us() const {
  const double tick = static_cast<double>(config_.tick_us);
  const double want = config_.base_delay_ticks * tick + static_cast<double>(config_.margin_us) +
                      config_.jitter_factor * jitter_us_;
  const double lo = config_.min_delay_ticks * tick;
  const double hi = std::max(lo, static_cast<double>(config_.max_delay_us));
  return static_cast<std::int64_t>(std::clamp(want, lo, hi));
}

bool InterpolationBuffer::push(std::uint32_t tick, std::int64_t server_time_us,
                               std::span<const EntityPose> changed, std::int64_t arrival_local_us) {
  if (have_snapshot_ && (tick <= newest_tick_ || server_time_us <= newest_time_us_)) {
    ++rejected_;
    return false;
  }
  if (have_snapshot_) {
    // Transit-time variation: how much later (or earlier) this one came than the server's
    // spacing says it should have; independent of the clock offset.
    // In double: a server's clock is the peer's word, and int64 differences of any two can
    // overflow.
    const double deviation =
        (static_cast<double>(arrival_local_us) - static_cast<double>(last_arrival_us_)) -
        (static_cast<double>(server_time_us) - static_cast<double>(newest_time_us_));
    jitter_us_ += config_.jitter_gain * (std::fabs(deviation) - jitter_us_);
  }
  const bool had_previous = have_snapshot_;
  const std::int64_t previous_time = newest_time_us_;
  for (const EntityPose& ep : changed) {
    if (ep.entity >= config_.max_entities) {
      ++ignored_;
      continue;
    }
    if (ep.entity >= tracks_.size()) tracks_.resize(std::size_t{ep.entity} + 1);
    Track& tr = tracks_[ep.entity];
    if (!tr.present) {
      tr.present = true;
      entities_.push_back(ep.entity);
      entities_sorted_ = false;
    }
    // Absent from the snapshots in between means unchanged: it stood still until the previous
    // tick and moved only since.
    if (had_previous && !tr.samples.empty() && tr.samples.back().time_us < previous_time) {
      tr.samples.push_back({previous_time, tr.samples.back().pose});
    }
    if (!tr.samples.empty() && tr.samples.back().time_us == server_time_us) {
      tr.samples.back().pose = ep.pose;  // listed twice in one snapshot: the last one wins
    } else {
      tr.samples.push_back({server_time_us, ep.pose});
    }
    const std::size_t cap = std::max<std::size_t>(config_.max_samples_per_entity, 2);
    if (tr.samples.size() > cap) {
      tr.samples.erase(tr.samples.begin(),
                       tr.samples.begin() + static_cast<std::ptrdiff_t>(tr.samples.size() - cap));
    }
  }
  have_snapshot_ = true;
  newest_tick_ = tick;
  newest_time_us_ = server_time_us;
  last_arrival_us_ = arrival_local_us;
  return true;
}

void InterpolationBuffer::erase(EntityId entity) {
  if (entity >= tracks_.size() || !tracks_[entity].present) return;
  tracks_[entity] = Track{};
  entities_.erase(std::find(entities_.begin(), entities_.end(), entity));
}

void InterpolationBuffer::clear() {
  *this = InterpolationBuffer(config_);
}

void InterpolationBuffer::continue_delay(const InterpolationBuffer& from) {
  delay_us_ = from.delay_us_;
  jitter_us_ = from.jitter_us_;
}

std::int64_t InterpolationBuffer::render_time(std::int64_t server_now_us) {
  if (!clock_started_) {
    clock_started_ = true;
    last_server_now_us_ = server_now_us;
  }
  // In double: a clock offset from a bad Pong may put the two times far apart (no overflow).
  const double elapsed =
      std::max(0.0, static_cast<double>(server_now_us) - static_cast<double>(last_server_now_us_));
  last_server_now_us_ = std::max(last_server_now_us_, server_now_us);
  const double target = static_cast<double>(target_delay_us());
  if (target > delay_us_) {
    delay_us_ = std::min(target, delay_us_ + config_.delay_grow_rate * elapsed);
  } else {
    delay_us_ = std::max(target, delay_us_ - config_.delay_shrink_rate * elapsed);
  }
  std::int64_t t = 0;
  if (__builtin_sub_overflow(server_now_us, static_cast<std::int64_t>(delay_us_), &t)) {
    return std::numeric_limits<std::int64_t>::min();  // the clock is nonsense: render the oldest
  }
  return t;
}

Pose InterpolationBuffer::evaluate(const Track& tr, std::int64_t t, SampleKind& kind) const {
  const std::vector<Sample>& s = tr.samples;
  if (t < s.front().time_us) {  // before anything known: its first pose
    kind = SampleKind::Held;
    return s.front().pose;
  }
  // The first sample after t; the bracket is [it - 1, it].
  const auto it = std::upper_bound(s.begin(), s.end(), t,
                                   [](std::int64_t x, const Sample& a) { return x < a.time_us; });
  if (it != s.end()) {
    const Sample& a = *(it - 1);
    const Sample& b = *it;
    kind = SampleKind::Interpolated;
    const double alpha = (static_cast<double>(t) - static_cast<double>(a.time_us)) /
                         (static_cast<double>(b.time_us) - static_cast<double>(a.time_us));
    return interpolate(a.pose, b.pose, static_cast<float>(alpha));
  }
  const Sample& last = s.back();
  // Not in the newest snapshot means it did not move since; one sample has no velocity.
  if (s.size() < 2 || last.time_us < newest_time_us_) {
    kind = SampleKind::Held;
    return last.pose;
  }
  const Sample& prev = s[s.size() - 2];
  std::int64_t ahead = 0;
  if (__builtin_sub_overflow(t, last.time_us, &ahead))
    ahead = std::numeric_limits<std::int64_t>::max();
  const std::int64_t capped = std::min(ahead, config_.max_extrapolation_us);
  kind = ahead > config_.max_extrapolation_us ? SampleKind::Held : SampleKind::Extrapolated;
  const float ratio =
      static_cast<float>(static_cast<double>(capped) /
                         (static_cast<double>(last.time_us) - static_cast<double>(prev.time_us)));
  // World-frame rotation per interval, on the shorter arc, scaled by the time ahead.
  const AxisAngle turn = to_axis_angle(canonical(last.pose.q * conjugate(prev.pose.q)));
  const Quat q = normalize_fast(from_unit_axis_angle(turn.axis, turn.angle * ratio) * last.pose.q);
  return {q, last.pose.p + ratio * (last.pose.p - prev.pose.p)};
}

const std::vector<EntityPose>& InterpolationBuffer::sample(std::int64_t render_time_us) {
  if (!entities_sorted_) {
    std::sort(entities_.begin(), entities_.end());
    entities_sorted_ = true;
  }
  out_.clear();
  stats_ = {};
  for (const EntityId e : entities_) {
    Track& tr = tracks_[e];
    SampleKind kind{};
    out_.push_back({e, evaluate(tr, render_time_us, kind)});
    switch (kind) {
      case SampleKind::Interpolated:
        ++stats_.interpolated;
        break;
      case SampleKind::Extrapolated:
        ++stats_.extrapolated;
        break;
      case SampleKind::Held:
        ++stats_.held;
        break;
    }
    // Keep the last sample at or before the render time (and one before the newest, for the
    // velocity): everything older can no longer be asked for.
    auto& s = tr.samples;
    const auto after =
        std::upper_bound(s.begin(), s.end(), render_time_us,
                         [](std::int64_t x, const Sample& a) { return x < a.time_us; });
    std::ptrdiff_t keep_from = (after - s.begin()) - 1;
    keep_from = std::min<std::ptrdiff_t>(keep_from, static_cast<std::ptrdiff_t>(s.size()) - 2);
    if (keep_from > 0) s.erase(s.begin(), s.begin() + keep_from);
  }
  return out_;
}

std::optional<Pose> InterpolationBuffer::pose_at(EntityId entity, std::int64_t render_time_us,
                                                 SampleKind* kind) const {
  if (entity >= tracks_.size() || !tracks_[entity].present) return std::nullopt;
  SampleKind k{};
  const Pose p = evaluate(tracks_[entity], render_time_us, k);
  if (kind != nullptr) *kind = k;
  return p;
}

std::optional<std::uint32_t> InterpolationBuffer::newest_tick() const {
  if (!have_snapshot_) return std::nullopt;
  return newest_tick_;
}

std::optional<std::int64_t> InterpolationBuffer::newest_server_time_us() const {
  if (!have_snapshot_) return std::nullopt;
  return newest_time_us_;
}

std::size_t InterpolationBuffer::stored_samples() const {
  std::size_t n = 0;
  for (const EntityId e : entities_) n += tracks_[e].samples.size();
  return n;
}

}  // namespace vw::client
