// Big piles (scenes::build_pile): as the upper layers land nothing is pushed below the floor or
// out of the room. Bounded in time: only until the upper layers have landed.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <string>
#include <vector>

#include <gtest/gtest.h>
#include <glm/geometric.hpp>

#include "physics_helpers.hpp"
#include "vw/world/scenes.hpp"
#include "vw/world/world.hpp"

namespace {

using namespace vw;

// The lowest a pile body may be: its centre half a body (0.2 m) above the floor top (y = 0),
// less a generous penetration allowance; and inside the room's walls.
void expect_inside_room(const World& w, int step, int& checked) {
  for (ModelId id : w.models()) {
    const auto i = *w.info(id);
    if (i.kind != ModelKind::Dynamic) continue;
    ++checked;
    ASSERT_GT(i.pose.p.y, 0.1f) << i.name << " below the floor at step " << step;
    ASSERT_LT(std::fabs(i.pose.p.x), scenes::kRoomHalf) << i.name << " out of the room";
    ASSERT_LT(std::fabs(i.pose.p.z), scenes::kRoomHalf) << i.name << " out of the room";
  }
}

// Until the top layer has landed: it starts 0.5 m a layer up, so sqrt(2 h / g) plus a margin.
void run_pile(int bodies, int steps) {
  World w;
  ASSERT_TRUE(scenes::build_pile(w, bodies, 7).has_value());
  int checked = 0;
  for (int i = 0; i < steps; ++i) {
    w.step(1.0f / 60.0f);
    if (i % 10 == 9) expect_inside_room(w, i, checked);
  }
  expect_inside_room(w, steps, checked);
  EXPECT_GT(checked, bodies);
}

TEST(PhysicsPiles, ThousandBodiesStayAboveTheFloor) {
  run_pile(1000, 150);
}

TEST(PhysicsPiles, TwoThousandBodiesStayAboveTheFloor) {
  run_pile(2000, 100);
}

// 20 layers: the top one lands after about 90 steps; the lower layers are struck until ~150.
TEST(PhysicsPiles, FiveThousandBodiesStayAboveTheFloor) {
  run_pile(5000, 150);
}

// A snapshot of a pile while it settles, restored into a world that never stepped, goes on
// bit-identically: the contact cache it carries holds the settled convex pairs' manifolds,
// which the step reuses instead of finding again (without them the fresh world found new points
// and parted from the original in its first step).
TEST(PhysicsPiles, SettlingPileSnapshotRestoresIntoAFreshWorld) {
  constexpr float kDt = 1.0f / 60.0f;
  World w;
  ASSERT_TRUE(scenes::build_pile(w, 300, 7).has_value());
  for (int i = 0; i < 90; ++i) w.step(kDt);
  const WorldSnapshot mid = w.snapshot();
  std::vector<std::uint64_t> hashes;
  for (int i = 0; i < 30; ++i) {
    w.step(kDt);
    hashes.push_back(w.state_hash());
  }
  World fresh;
  ASSERT_TRUE(scenes::build_pile(fresh, 300, 7).has_value());
  ASSERT_TRUE(fresh.restore(mid).has_value());
  for (std::size_t i = 0; i < hashes.size(); ++i) {
    fresh.step(kDt);
    ASSERT_EQ(fresh.state_hash(), hashes[i]) << "step " << i << " after the restore";
  }
}

int asleep(const World& w) {
  int n = 0;
  for (ModelId id : w.models()) n += w.info(id)->kind == ModelKind::Dynamic && w.info(id)->sleeping;
  return n;
}

// The pile settles and most of it sleeps, although a few bodies still move (they meet sleeping
// ones as immovable); a body dropped on it later wakes what it lands on, and nothing ends below
// the floor.
void settle_and_drop(int bodies, int settle_steps) {
  World w;
  ASSERT_TRUE(scenes::build_pile(w, bodies, 7).has_value());
  int checked = 0;
  for (int i = 0; i < settle_steps; ++i) {
    w.step(1.0f / 60.0f);
    if (i % 10 == 9) expect_inside_room(w, i, checked);
    if (i % 60 == 59) std::printf("  %d s: %d of %d asleep\n", (i + 1) / 60, asleep(w), bodies);
  }
  EXPECT_GE(asleep(w), bodies * 8 / 10) << "most of the settled pile sleeps";

  // The topmost sleeping body, lifted 1.5 m, falls back onto the sleeping bodies it rested on.
  ModelId top;
  float top_y = -1e9f;
  for (ModelId id : w.models()) {
    const auto i = *w.info(id);
    if (i.kind == ModelKind::Dynamic && i.sleeping && i.pose.p.y > top_y)
      top = id, top_y = i.pose.p.y;
  }
  const Pose was = w.info(top)->pose;
  std::vector<ModelId> below;  // asleep, under the drop point
  for (ModelId id : w.models()) {
    const auto i = *w.info(id);
    const float dx = i.pose.p.x - was.p.x, dz = i.pose.p.z - was.p.z;
    if (id != top && i.sleeping && dx * dx + dz * dz < 0.5f * 0.5f && i.pose.p.y < was.p.y) {
      below.push_back(id);
    }
  }
  ASSERT_FALSE(below.empty()) << "the top body rests on sleeping ones, at y " << was.p.y;
  ASSERT_TRUE(w.set_pose(top, {was.q, was.p + Vec3(0, 1.5f, 0)}).has_value());
  int woken = 0;
  for (int i = 0; i < 120; ++i) {
    w.step(1.0f / 60.0f);
    for (ModelId id : w.woke()) woken += std::count(below.begin(), below.end(), id) > 0;
  }
  EXPECT_GT(woken, 0) << "the dropped body wakes what it lands on";
  expect_inside_room(w, settle_steps + 120, checked);
}

TEST(PhysicsPiles, ThousandBodiesSleepOnceSettled) {
  settle_and_drop(1000, 360);
}

TEST(PhysicsPiles, TwoThousandBodiesSleepOnceSettled) {
  settle_and_drop(2000, 360);
}

// A body driven slowly (slower than a hit that wakes, 2 x sleep_linear) against a sleeping one
// on a low-friction floor, tick after tick (as a character pushes a crate): the push, beyond
// what the sleeper's friction holds (0.05 here: a pusher reset to 0.04 m/s each
// tick outdoes it at 30 Hz), adds up until the sleeper wakes and both move on together.
// A single slow touch that is not kept up leaves it asleep. At 30, 60 and 90 Hz.
struct PushResult {
  bool woke = false;
  float moved = 0;  // m, the sleeper's centre
};

// A sleeping crate on the low-friction floor and a pusher touching it from -x.
struct PushScene {
  World w;
  ModelId crate, pusher;
  PushScene() {
    physics_test::add_slab(w, "floor", {10, 0.5f, 10}, {0, -0.5f, 0}, 0.0f, 0.05f);
    const MeshId cube = physics_test::box_mesh(w, Vec3(0.1f), "crate");
    crate = physics_test::add_model(w, "crate", cube, Pose::translation({0, 0.1f, 0}),
                                    ModelKind::Dynamic, 0.0f, 0.05f);
    pusher = physics_test::add_model(w, "pusher", cube, Pose::translation({-0.2f, 0.1f, 0}),
                                     ModelKind::Dynamic, 0.0f, 0.0f);
    EXPECT_TRUE(
        w.set_body_state(crate, w.info(crate)->pose, Vec3(0.0f), Vec3(0.0f), true).has_value());
  }
};

PushResult push_sleeper(float hz, float speed, int driven_ticks, int ticks) {
  PushScene scene;
  World& w = scene.w;
  const ModelId crate = scene.crate, pusher = scene.pusher;
  const Pose at_rest = w.info(crate)->pose;
  PushResult out;
  for (int i = 0; i < ticks; ++i) {
    if (i < driven_ticks) {
      EXPECT_TRUE(w.set_velocity(pusher, {speed, 0, 0}, Vec3(0.0f)).has_value());
    }
    w.step(1.0f / hz);
    for (ModelId id : w.woke()) out.woke |= id == crate;
  }
  out.moved = glm::distance(w.info(crate)->pose.p, at_rest.p);
  return out;
}

TEST(PhysicsSleep, SustainedSlowPushWakesASleeper) {
  for (float hz : {30.0f, 60.0f, 90.0f}) {
    for (float speed : {0.04f, 0.06f, 0.09f}) {
      const int second = static_cast<int>(hz);
      const PushResult r = push_sleeper(hz, speed, second, second);
      EXPECT_TRUE(r.woke) << hz << " Hz, " << speed << " m/s";
      // Driven at `speed` for a second, less the ticks before it woke and what friction takes
      // (at 30 Hz and 0.04 m/s, 0.016 m/s of each tick's 0.04).
      EXPECT_GT(r.moved, 0.25f * speed) << hz << " Hz, " << speed << " m/s";
    }
  }
}

TEST(PhysicsSleep, ASingleSlowTouchLeavesASleeperAsleep) {
  for (float hz : {30.0f, 60.0f, 90.0f}) {
    const PushResult r = push_sleeper(hz, 0.06f, 1, static_cast<int>(hz));
    EXPECT_FALSE(r.woke) << hz << " Hz";
    EXPECT_EQ(r.moved, 0.0f) << hz << " Hz";
  }
}

// The slow push's build-up is part of the world's state: a snapshot taken while it adds up and
// restored (after the sleeper woke in the meantime) wakes the sleeper at the same tick, with the
// same state hash, as the run that was never restored. Without push_excess in the snapshot the
// restored run started the build-up again from the later state and woke later.
TEST(PhysicsSleep, SlowPushBuildUpSurvivesSnapshotAndRestore) {
  PushScene scene;
  World& w = scene.w;
  const ModelId crate = scene.crate, pusher = scene.pusher;
  constexpr float kDt = 1.0f / 60.0f;
  constexpr int kTicks = 60;
  // One tick of the push: the pusher driven at 0.03 m/s (a few ticks of build-up before the
  // crate wakes); the tick the crate woke, or -1.
  auto tick = [&](int i) {
    EXPECT_TRUE(w.set_velocity(pusher, {0.03f, 0, 0}, Vec3(0.0f)).has_value());
    w.step(kDt);
    for (ModelId id : w.woke()) {
      if (id == crate) return i;
    }
    return -1;
  };
  WorldSnapshot mid;
  int woke_at = -1, snapshot_at = -1;
  std::uint64_t end_hash = 0;
  for (int i = 0; i < kTicks; ++i) {
    // Snapshot once the push has gone on for two ticks and the crate is still asleep.
    if (snapshot_at < 0 && i >= 2 && w.info(crate)->sleeping) {
      mid = w.snapshot();
      snapshot_at = i;
    }
    if (const int t = tick(i); t >= 0 && woke_at < 0) woke_at = t;
  }
  end_hash = w.state_hash();
  ASSERT_GT(woke_at, snapshot_at + 1) << "the crate must wake some ticks after the snapshot";
  ASSERT_TRUE(w.restore(mid).has_value());
  int woke_again = -1;
  for (int i = snapshot_at; i < kTicks; ++i) {
    if (const int t = tick(i); t >= 0 && woke_again < 0) woke_again = t;
  }
  EXPECT_EQ(woke_again, woke_at);
  EXPECT_EQ(w.state_hash(), end_hash);
}

}  // namespace

// A row of six crates side by side on the floor with a seventh on the first, all settled and
// asleep, and a kinematic paddle 2 cm short of the first.
struct RowScene {
  World w;
  std::vector<ModelId> row;
  ModelId top, paddle;
  RowScene() {
    physics_test::add_slab(w, "floor", {10, 0.5f, 10}, {0, -0.5f, 0});
    const MeshId cube = physics_test::box_mesh(w, Vec3(0.1f), "crate");
    for (int i = 0; i < 6; ++i) {
      row.push_back(physics_test::add_model(
          w, "crate" + std::to_string(i), cube,
          Pose::translation({0.2f * static_cast<float>(i), 0.1f, 0}), ModelKind::Dynamic));
    }
    top = physics_test::add_model(w, "top", cube, Pose::translation({0, 0.3f, 0}),
                                  ModelKind::Dynamic);
    paddle = physics_test::add_model(w, "paddle",
                                     physics_test::box_mesh(w, {0.05f, 0.3f, 0.3f}, "paddle"),
                                     Pose::translation({-0.17f, 0.3f, 0}), ModelKind::Kinematic);
  }
  // Steps until every crate sleeps (at most 3 s); whether they all do.
  bool settle() {
    for (int i = 0; i < 180; ++i) {
      w.step(1.0f / 60.0f);
      if (asleep(w) == 7) return true;
    }
    return false;
  }
};

// The paddle coming on slowly (0.05 m/s) at the settled row wakes the crate it touches and the
// one resting on that, not the crates beside it: those stay asleep until pushed in turn.
TEST(PhysicsSleep, MovingKinematicWakesWhatItTouchesAndWhatRestsOnIt) {
  RowScene scene;
  World& w = scene.w;
  ASSERT_TRUE(scene.settle()) << asleep(w) << " of 7 crates asleep after 3 s";
  const float x0 = w.info(scene.paddle)->pose.p.x;
  std::vector<ModelId> first_woken;
  for (int i = 0; i < 120 && first_woken.empty(); ++i) {
    const float x = x0 + 0.05f * static_cast<float>(i + 1) / 60.0f;
    ASSERT_TRUE(w.set_kinematic_target(scene.paddle, Pose::translation({x, 0.3f, 0})).has_value());
    w.step(1.0f / 60.0f);
    first_woken.assign(w.woke().begin(), w.woke().end());
  }
  std::sort(first_woken.begin(), first_woken.end());
  std::vector<ModelId> expected{scene.row[0], scene.top};
  std::sort(expected.begin(), expected.end());
  EXPECT_EQ(first_woken, expected) << "the touched crate and the one on it, nothing beside";
  for (std::size_t i = 2; i < scene.row.size(); ++i) {
    EXPECT_TRUE(w.info(scene.row[i])->sleeping) << "crate" << i;
  }
  // The paddle goes on 5 cm more and stops: what it pushed sleeps again within 3 s, on the floor.
  const float x1 = w.info(scene.paddle)->pose.p.x;
  for (int i = 0; i < 60; ++i) {
    const float x = x1 + 0.05f * static_cast<float>(i + 1) / 60.0f;
    ASSERT_TRUE(w.set_kinematic_target(scene.paddle, Pose::translation({x, 0.3f, 0})).has_value());
    w.step(1.0f / 60.0f);
  }
  EXPECT_TRUE(scene.settle()) << asleep(w) << " of 7 crates asleep 3 s after the paddle stopped";
  for (ModelId id : scene.row) EXPECT_GT(w.info(id)->pose.p.y, 0.09f) << w.info(id)->name;
  EXPECT_GT(w.info(scene.top)->pose.p.y, 0.29f);
}

// Balls thrown at 8 m/s into the settled large world (scenes::build_large_world, 5,000 bodies
// in stacks, as the server's bots throw them): they wake the bodies they disturb, not waves
// through the rooms; those sleep again within seconds; nothing ends below the floor. Prints the
// distinct bodies woken (a figure for docs/PERFORMANCE.md).
TEST(PhysicsSleep, BallsThrownIntoTheSettledLargeWorldWakeWhatTheyHit) {
  World w;
  ASSERT_TRUE(scenes::build_large_world(w).has_value());
  for (int i = 0; i < 60; ++i) w.step(1.0f / 60.0f);
  const int settled = asleep(w);
  ASSERT_GE(settled, 4900) << "the large world settles within 1 s";
  // Every 400th sleeping box: a ball 1 m beside it, thrown at it level.
  const MeshId ball = physics_test::ball_mesh(w, 0.1f);
  std::vector<ModelId> targets;
  int k = 0;
  for (ModelId id : w.models()) {
    const auto i = *w.info(id);
    if (i.kind == ModelKind::Dynamic && i.sleeping && k++ % 400 == 0) targets.push_back(id);
  }
  for (std::size_t t = 0; t < targets.size(); ++t) {
    const Vec3 at = w.info(targets[t])->pose.p;
    const ModelId b =
        physics_test::add_model(w, "thrown" + std::to_string(t), ball,
                                Pose::translation(at - Vec3(1, 0, 0)), ModelKind::Dynamic);
    ASSERT_TRUE(w.set_velocity(b, {8, 0, 0}, Vec3(0.0f)).has_value());
  }
  std::vector<ModelId> woken;
  for (int i = 0; i < 240; ++i) {
    w.step(1.0f / 60.0f);
    woken.insert(woken.end(), w.woke().begin(), w.woke().end());
  }
  std::sort(woken.begin(), woken.end());
  woken.erase(std::unique(woken.begin(), woken.end()), woken.end());
  std::printf("  %zu balls thrown: %zu bodies woken in 4 s, %d of %d asleep after (%d before)\n",
              targets.size(), woken.size(), asleep(w), 5000 + static_cast<int>(targets.size()),
              settled);
  EXPECT_LT(woken.size(), 30 * targets.size()) << "the balls woke waves of bodies";
  EXPECT_GE(asleep(w), settled - 54) << "what the balls disturbed sleeps again";
  for (ModelId id : w.models()) {
    const auto i = *w.info(id);
    if (i.kind == ModelKind::Dynamic) {
      EXPECT_GT(i.pose.p.y, 0.0f) << i.name << " below the floor";
    }
  }
}

// A kinematic walker (an avatar's size, 0.4 x 1.8 x 0.4 m) wading at 0.3 m/s for 2 s into the
// settled 1,000-body pile, whose bodies all touch one another: it wakes what it pushes and what
// rests on that (116 at most at once), not the pile (the old flood over the touching group:
// 855); nothing ends below the floor. Prints the figures.
TEST(PhysicsSleep, AWalkerIntoTheSettledPileWakesWhatItPushes) {
  World w;
  ASSERT_TRUE(scenes::build_pile(w, 1000, 7).has_value());
  for (int i = 0; i < 360; ++i) w.step(1.0f / 60.0f);
  const int settled = asleep(w);
  ASSERT_GE(settled, 900);
  const MeshId body = physics_test::box_mesh(w, {0.2f, 0.9f, 0.2f}, "walker");
  const ModelId walker = physics_test::add_model(
      w, "walker", body, Pose::translation({-3.0f, 0.95f, 0}), ModelKind::Kinematic);
  std::vector<ModelId> woken;
  int most_awake = 0, checked = 0;
  for (int i = 0; i < 120; ++i) {
    const float x = -3.0f + 0.3f * static_cast<float>(i + 1) / 60.0f;
    ASSERT_TRUE(w.set_kinematic_target(walker, Pose::translation({x, 0.95f, 0})).has_value());
    w.step(1.0f / 60.0f);
    woken.insert(woken.end(), w.woke().begin(), w.woke().end());
    most_awake = std::max(most_awake, 1000 - asleep(w));
    if (i % 10 == 9) expect_inside_room(w, i, checked);
  }
  std::sort(woken.begin(), woken.end());
  woken.erase(std::unique(woken.begin(), woken.end()), woken.end());
  std::printf("  %d of 1000 asleep before; %zu woken, at most %d awake at once, %d asleep after\n",
              settled, woken.size(), most_awake, asleep(w));
  EXPECT_GT(woken.size(), 0u) << "the walker pushes into the pile";
  EXPECT_LT(most_awake, 300) << "the walker woke the pile";
}
