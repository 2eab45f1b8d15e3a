// The client's jitter buffer: interpolation, shorter-arc slerp, capped extrapolation, adaptive
// delay, bounded memory and deltas that carry only changed entities.
#include <cmath>
#include <limits>
#include <random>
#include <vector>

#include <gtest/gtest.h>

#include "test_helpers.hpp"
#include "vw/client/interpolation.hpp"
#include "vw/geometry/quaternion.hpp"

namespace {

using vw::Pose;
using vw::Quat;
using vw::Vec3;
using vw::client::EntityPose;
using vw::client::InterpolationBuffer;
using vw::client::InterpolationConfig;
using vw::client::SampleKind;

constexpr std::int64_t kTick = 16'667;

// Constant linear and angular velocity (world frame), the exact pose at any time.
struct Motion {
  Vec3 p0, v;
  Quat q0;
  Vec3 axis;    // unit
  float omega;  // rad/s
  Pose at(std::int64_t t_us) const {
    const float t = static_cast<float>(t_us) * 1e-6f;
    return {vw::from_unit_axis_angle(axis, omega * t) * q0, p0 + t * v};
  }
};

::testing::AssertionResult near_pose(const Pose& a, const Pose& b, float pos_tol, float rad_tol) {
  const float angle = vw::angle_between(a.q, b.q);
  if (angle > rad_tol) return ::testing::AssertionFailure() << "rotations differ by " << angle;
  return vwtest::near_vec(a.p, b.p, pos_tol);
}

std::vector<EntityPose> poses_at(const std::vector<Motion>& motions, std::int64_t t) {
  std::vector<EntityPose> out;
  for (std::size_t i = 0; i < motions.size(); ++i) {
    out.push_back({static_cast<vw::client::EntityId>(i), motions[i].at(t)});
  }
  return out;
}

}  // namespace

TEST(ClientInterp, ConstantVelocityBetweenSnapshotsIsExact) {
  // Slow (slerp's near-identity branch) and fast (the true slerp) turns.
  const std::vector<Motion> motions = {
      {{1, 2, 3}, {0.5f, 0, -2}, Quat::identity(), {0, 1, 0}, 1.0f},
      {{-4, 0, 1}, {3, 1, 0}, *vw::normalize({0.9f, 0.1f, 0.3f, -0.2f}), {0.6f, 0.8f, 0}, 6.0f}};
  InterpolationBuffer buf;
  for (std::uint32_t k = 1; k <= 30; ++k) {  // within max_samples_per_entity
    const std::int64_t t = k * kTick;
    const auto poses = poses_at(motions, t);
    ASSERT_TRUE(buf.push(k, t, poses, t + 5'000));
  }
  std::mt19937 rng(7);
  std::uniform_int_distribution<std::int64_t> when(kTick, 30 * kTick);
  for (int i = 0; i < 500; ++i) {
    const std::int64_t t = when(rng);
    for (std::size_t e = 0; e < motions.size(); ++e) {
      SampleKind kind{};
      const auto p = buf.pose_at(static_cast<vw::client::EntityId>(e), t, &kind);
      ASSERT_TRUE(p.has_value());
      EXPECT_EQ(kind, SampleKind::Interpolated);
      EXPECT_TRUE(near_pose(*p, motions[e].at(t), 1e-4f, 2e-4f)) << e << " at " << t;
    }
  }
  const auto& all = buf.sample(20 * kTick + 1234);
  ASSERT_EQ(all.size(), 2u);
  EXPECT_EQ(all[0].entity, 0u);
  EXPECT_EQ(all[1].entity, 1u);
  EXPECT_EQ(buf.last_stats().interpolated, 2u);
}

TEST(ClientInterp, ShorterArcAcrossSignFlip) {
  // The server may send q or -q for the same rotation: the midpoint must be halfway along the
  // shorter arc, not most of the way round.
  const Quat q0 = *vw::from_axis_angle({0, 0, 1}, 0.2f);
  const Quat q1 = *vw::from_axis_angle({0, 0, 1}, 0.6f);
  InterpolationBuffer buf;
  const EntityPose a{3, {q0, {0, 0, 0}}}, b{3, {-q1, {2, 0, 0}}};
  ASSERT_TRUE(buf.push(1, kTick, {&a, 1}, kTick));
  ASSERT_TRUE(buf.push(2, 2 * kTick, {&b, 1}, 2 * kTick));
  const auto mid = buf.pose_at(3, kTick + kTick / 2);
  ASSERT_TRUE(mid.has_value());
  EXPECT_NEAR(vw::angle_between(mid->q, *vw::from_axis_angle({0, 0, 1}, 0.4f)), 0.0f, 2e-3f);
  EXPECT_NEAR(mid->p.x, 1.0f, 1e-3f);
  // And extrapolation past the flip keeps turning the short way: +0.4 rad per tick.
  const auto ahead = buf.pose_at(3, 3 * kTick);
  ASSERT_TRUE(ahead.has_value());
  EXPECT_NEAR(vw::angle_between(ahead->q, *vw::from_axis_angle({0, 0, 1}, 1.0f)), 0.0f, 2e-3f);
}

TEST(ClientInterp, ExtrapolationIsCappedThenHeld) {
  const Motion m{{0, 1, 0}, {2, 0, 1}, Quat::identity(), {0, 1, 0}, 1.5f};
  InterpolationConfig cfg;
  cfg.max_extrapolation_us = 100'000;
  InterpolationBuffer buf(cfg);
  std::int64_t last = 0;
  for (std::uint32_t k = 1; k <= 10; ++k) {
    last = k * kTick;
    const EntityPose ep{0, m.at(last)};
    buf.push(k, last, {&ep, 1}, last);
  }
  SampleKind kind{};
  // Snapshots stop: within the cap it follows the motion.
  for (std::int64_t dt : {10'000, 50'000, 100'000}) {
    const auto p = buf.pose_at(0, last + dt, &kind);
    EXPECT_EQ(kind, SampleKind::Extrapolated) << dt;
    EXPECT_TRUE(near_pose(*p, m.at(last + dt), 1e-3f, 1e-3f)) << dt;
  }
  // Past it, the pose at the cap is held: no runaway.
  const Pose at_cap = *buf.pose_at(0, last + 100'000);
  for (std::int64_t dt : {100'001, 250'000, 10'000'000}) {
    const auto p = buf.pose_at(0, last + dt, &kind);
    EXPECT_EQ(kind, SampleKind::Held) << dt;
    EXPECT_TRUE(near_pose(*p, at_cap, 1e-6f, 1e-6f)) << dt;
  }
  // sample() agrees and counts it.
  const auto& s = buf.sample(last + 400'000);
  ASSERT_EQ(s.size(), 1u);
  EXPECT_TRUE(near_pose(s[0].pose, at_cap, 1e-6f, 1e-6f));
  EXPECT_EQ(buf.last_stats().held, 1u);
}

TEST(ClientInterp, MissingEntitiesKeepTheirLastPose) {
  // Entity 1 moves every tick; entity 2 is only in tick 1 and again in tick 5 (deltas carry only
  // what changed), so it stood still until tick 4 and moved between 4 and 5.
  InterpolationBuffer buf;
  const Pose p2a = Pose::translation({5, 0, 0}), p2b = Pose::translation({7, 0, 0});
  for (std::uint32_t k = 1; k <= 8; ++k) {
    const std::int64_t t = k * kTick;
    std::vector<EntityPose> delta = {{1, Pose::translation({float(k), 0, 0})}};
    if (k == 1) delta.push_back({2, p2a});
    if (k == 5) delta.push_back({2, p2b});
    ASSERT_TRUE(buf.push(k, t, delta, t));
  }
  EXPECT_EQ(buf.entity_count(), 2u);
  EXPECT_TRUE(near_pose(*buf.pose_at(2, 3 * kTick), p2a, 1e-6f, 1e-6f));
  EXPECT_TRUE(near_pose(*buf.pose_at(2, 4 * kTick), p2a, 1e-6f, 1e-6f));
  EXPECT_NEAR(buf.pose_at(2, 4 * kTick + kTick / 2)->p.x, 6.0f, 1e-3f);
  // Absent from the newest snapshot: it has stopped, so it is held, not extrapolated.
  SampleKind kind{};
  EXPECT_TRUE(near_pose(*buf.pose_at(2, 7 * kTick, &kind), p2b, 1e-6f, 1e-6f));
  EXPECT_EQ(kind, SampleKind::Held);
  EXPECT_TRUE(near_pose(*buf.pose_at(2, 9 * kTick, &kind), p2b, 1e-6f, 1e-6f));
  EXPECT_EQ(kind, SampleKind::Held);
  const auto& s = buf.sample(6 * kTick);
  ASSERT_EQ(s.size(), 2u);
  EXPECT_EQ(s[0].entity, 1u);
  EXPECT_NEAR(s[0].pose.p.x, 6.0f, 1e-4f);
  EXPECT_EQ(s[1].entity, 2u);
  EXPECT_NEAR(s[1].pose.p.x, 7.0f, 1e-6f);
  // A despawned entity is forgotten.
  buf.erase(2);
  EXPECT_FALSE(buf.pose_at(2, 6 * kTick).has_value());
  EXPECT_EQ(buf.sample(6 * kTick).size(), 1u);
}

TEST(ClientInterp, OldAndDuplicateSnapshotsAreIgnored) {
  InterpolationBuffer buf;
  const EntityPose a{0, Pose::translation({1, 0, 0})}, b{0, Pose::translation({9, 9, 9})};
  EXPECT_TRUE(buf.push(5, 5 * kTick, {&a, 1}, 0));
  EXPECT_FALSE(buf.push(4, 4 * kTick, {&b, 1}, 10));  // reordered
  EXPECT_FALSE(buf.push(5, 5 * kTick, {&b, 1}, 20));  // duplicated
  EXPECT_EQ(buf.rejected_snapshots(), 2u);
  EXPECT_EQ(buf.newest_tick(), 5u);
  EXPECT_NEAR(buf.pose_at(0, 5 * kTick)->p.x, 1.0f, 0);
  // An id past max_entities is ignored rather than growing memory without bound.
  InterpolationConfig cfg;
  cfg.max_entities = 16;
  InterpolationBuffer small(cfg);
  const EntityPose big{1000, Pose::identity()};
  small.push(1, kTick, {&big, 1}, 0);
  EXPECT_EQ(small.entity_count(), 0u);
  EXPECT_EQ(small.ignored_entities(), 1u);
}

TEST(ClientInterp, AdaptiveDelayGrowsWithJitterAndShrinksBack) {
  InterpolationConfig cfg;
  InterpolationBuffer buf(cfg);
  const std::int64_t base = 2 * kTick + cfg.margin_us;
  EXPECT_EQ(buf.delay_us(), base);
  std::mt19937 rng(3);
  std::uniform_int_distribution<std::int64_t> jitter(0, 30'000);
  const EntityPose ep{0, Pose::identity()};
  std::int64_t previous_render = std::numeric_limits<std::int64_t>::min();
  std::int64_t last_arrival = 0;
  auto run = [&](std::uint32_t from, std::uint32_t to, bool jittery) {
    for (std::uint32_t k = from; k < to; ++k) {
      const std::int64_t t = k * kTick;
      // Arrivals in order, 20 ms latency plus, when jittery, up to 30 ms more.
      const std::int64_t arrival =
          std::max(last_arrival + 1, t + 20'000 + (jittery ? jitter(rng) : 0));
      last_arrival = arrival;
      buf.push(k, t, {&ep, 1}, arrival);
      const std::int64_t r = buf.render_time(t);
      ASSERT_GE(r, previous_render) << "the render clock ran backwards at tick " << k;
      previous_render = r;
    }
  };
  run(1, 200, false);
  EXPECT_NEAR(buf.jitter_us(), 0.0, 1.0);
  EXPECT_EQ(buf.delay_us(), base);
  run(200, 400, true);
  EXPECT_GT(buf.jitter_us(), 5'000.0);
  EXPECT_GT(buf.delay_us(), base + 15'000);
  EXPECT_LE(buf.delay_us(), cfg.max_delay_us);
  EXPECT_EQ(buf.target_delay_us(),
            std::clamp<std::int64_t>(
                static_cast<std::int64_t>(2.0 * double(kTick) + double(cfg.margin_us) +
                                          3.0 * buf.jitter_us()),
                kTick, cfg.max_delay_us));
  const std::int64_t grown = buf.delay_us();
  run(400, 1400, false);
  EXPECT_LT(buf.jitter_us(), 10.0);
  EXPECT_LT(buf.delay_us(), grown);
  EXPECT_LE(buf.delay_us(), base + 100);
  EXPECT_GE(buf.delay_us(), base);
}

TEST(ClientInterp, DelayIsClamped) {
  InterpolationConfig cfg;
  cfg.base_delay_ticks = 0;
  cfg.margin_us = 0;
  InterpolationBuffer low(cfg);
  EXPECT_EQ(low.target_delay_us(), kTick);  // never below one tick
  InterpolationBuffer high;
  const EntityPose ep{0, Pose::identity()};
  // Arrivals a second apart for ticks 16.7 ms apart: a huge jitter estimate.
  for (std::uint32_t k = 1; k < 100; ++k) high.push(k, k * kTick, {&ep, 1}, k * 1'000'000);
  EXPECT_EQ(high.target_delay_us(), 250'000);
  for (int i = 0; i < 100; ++i) high.render_time(i * 100'000);
  EXPECT_EQ(high.delay_us(), 250'000);
}

TEST(ClientInterp, MemoryIsBounded) {
  constexpr int kEntities = 100;
  InterpolationConfig cfg;
  InterpolationBuffer buf(cfg);
  std::vector<EntityPose> poses(kEntities);
  for (int e = 0; e < kEntities; ++e) poses[e].entity = static_cast<vw::client::EntityId>(e);
  std::size_t most = 0;
  for (std::uint32_t k = 1; k <= 5000; ++k) {
    const std::int64_t t = k * kTick;
    for (auto& p : poses) p.pose.p.x = static_cast<float>(k);
    buf.push(k, t, poses, t + 10'000);
    buf.sample(buf.render_time(t + 10'000));
    most = std::max(most, buf.stored_samples());
  }
  // The delay (~2 ticks) plus one sample before the render time and one ahead.
  EXPECT_LE(most, std::size_t{kEntities} * 5);
  // Without sample(), the per-entity cap holds.
  InterpolationBuffer idle(cfg);
  for (std::uint32_t k = 1; k <= 1000; ++k) idle.push(k, k * kTick, poses, k * kTick);
  EXPECT_EQ(idle.stored_samples(), std::size_t{kEntities} * cfg.max_samples_per_entity);
}

TEST(ClientInterp, ServerTimeFromLocalAppliesTheOffset) {
  EXPECT_EQ(vw::client::server_time_from_local(1'000'000, -250'000), 750'000);
  EXPECT_EQ(vw::client::server_time_from_local(5, 7), 12);
}

namespace {

// Found fuzzing (fuzz/regressions/client_session/render_time_overflow): a forged Pong put the
// server clock near the ends of int64; the render clock subtracted them and overflowed (UBSan).
TEST(ClientInterp, RenderTimeAtTheEndsOfTheClockDoesNotOverflow) {
  vw::client::InterpolationBuffer buf;
  const std::int64_t lo = std::numeric_limits<std::int64_t>::min() + 3;
  const std::int64_t hi = std::numeric_limits<std::int64_t>::max() - 3;
  (void)buf.render_time(lo);
  const std::int64_t r = buf.render_time(hi);
  EXPECT_LE(r, hi);
  EXPECT_EQ(buf.render_time(lo), std::numeric_limits<std::int64_t>::min());
}

// Found fuzzing (fuzz/regressions/client_session/server_time_past_int64): a snapshot's
// server_time_us past INT64_MAX reaches the buffer as a large negative time, and the next
// snapshot's spacing from it overflowed int64 (UBSan). Times at the ends of the clock are pushed,
// sampled and extrapolated without overflow, and a sane later snapshot still moves the entity.
TEST(ClientInterp, SnapshotTimesAtTheEndsOfTheClockDoNotOverflow) {
  vw::client::InterpolationBuffer buf;
  const std::int64_t lo = std::numeric_limits<std::int64_t>::min() + 16667;
  const EntityPose a{3, Pose::translation({0, 0, 0})};
  const EntityPose b{3, Pose::translation({1, 0, 0})};
  const EntityPose c{3, Pose::translation({2, 0, 0})};
  ASSERT_TRUE(buf.push(1, lo, {&a, 1}, 1'000));
  ASSERT_TRUE(buf.push(2, 33'334, {&b, 1}, 2'000));
  ASSERT_TRUE(buf.push(3, 50'000, {&c, 1}, 3'000));
  for (std::int64_t t :
       {lo, std::int64_t{0}, std::int64_t{40'000}, std::numeric_limits<std::int64_t>::max()}) {
    const auto p = buf.pose_at(3, t);
    ASSERT_TRUE(p.has_value());
    EXPECT_TRUE(std::isfinite(p->p.x)) << t;
  }
  EXPECT_NEAR(buf.pose_at(3, 41'667)->p.x, 1.5f, 1e-3f);
  (void)buf.sample(std::numeric_limits<std::int64_t>::max());
}

}  // namespace
