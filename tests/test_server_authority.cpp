// The server's authority, against a real World: inputs (finite, unit, speed, walls, reach, the
// walkable volume) and commands (grab in reach and sight, one holder, capped throws and pushes).
#include <cmath>
#include <limits>
#include <string>

#include <gtest/gtest.h>

#include "vw/geometry/primitives.hpp"
#include "vw/geometry/quaternion.hpp"
#include "vw/server/authority.hpp"
#include "vw/world/scenes.hpp"
#include "vw/world/world.hpp"

namespace {

using namespace vw;
using namespace vw::server;

// A floor, a wall across x = 1 (0.9 .. 1.1), a ball in front of the avatar, and another ball
// behind the wall; the avatar stands at the origin looking down -z.
struct Room {
  World world;
  AvatarIds me, other;
  AvatarPoses spawn;
  ModelId ball, hidden_ball;

  Room() {
    auto floor_mesh = world.add_mesh("floor", *primitives::box({5, 0.25f, 5}));
    auto wall_mesh = world.add_mesh("wall", *primitives::box({0.1f, 1.5f, 5}));
    auto ball_mesh = world.add_mesh("ball", *primitives::ico_sphere(0.1f, 2));
    ModelDef floor{
        "floor", *floor_mesh, ModelKind::Stationary, Pose::translation({0, -0.25f, 0}), {},
        Vec3(0), Vec3(0)};
    EXPECT_TRUE(world.add_model(floor));
    ModelDef wall{"wall",  *wall_mesh, ModelKind::Stationary, Pose::translation({1, 1.5f, 0}), {},
                  Vec3(0), Vec3(0)};
    EXPECT_TRUE(world.add_model(wall));
    ModelDef b{
        "ball",  *ball_mesh, ModelKind::Dynamic, Pose::translation({0.25f, 1.25f, -0.5f}), {},
        Vec3(0), Vec3(0)};
    ball = *world.add_model(b);
    b.name = "hidden_ball";
    b.pose = Pose::translation({1.4f, 1.25f, -0.3f});
    hidden_ball = *world.add_model(b);
    auto meshes = add_avatar_meshes(world);
    EXPECT_TRUE(meshes);
    spawn = spawn_poses(Pose::translation({0, 1.7f, 0}));
    me = *add_avatar(world, *meshes, "me", spawn, 0xff0000ffu);
    other = *add_avatar(world, *meshes, "other", spawn_poses(Pose::translation({-1, 1.7f, 0})),
                        0x00ff00ffu);
    world.commit();
  }

  // The spawn moved by d (head and hands together).
  AvatarPoses moved(const Vec3& d) const {
    AvatarPoses p = spawn;
    p.head.p += d;
    p.left.p += d;
    p.right.p += d;
    return p;
  }
};

TEST(ServerAuthority, AcceptsOrdinaryMotion) {
  Room r;
  const AvatarPoses next = r.moved({0.05f, 0, -0.05f});
  const InputVerdict v = check_input(r.world, r.me, r.spawn, next, 1.0f / 60);
  EXPECT_TRUE(v.ok()) << v.reason;
  EXPECT_EQ(v.accepted.head.p, next.head.p);
  EXPECT_EQ(v.accepted.right.p, next.right.p);
}

TEST(ServerAuthority, RefusesNonFiniteAndNonUnitPoses) {
  Room r;
  AvatarPoses next = r.spawn;
  next.head.p.x = std::numeric_limits<float>::quiet_NaN();
  next.left.q = Quat{0.9f, 0, 0, 0};
  next.right.p.y = std::numeric_limits<float>::infinity();
  const InputVerdict v = check_input(r.world, r.me, r.spawn, next, 1.0f / 60);
  EXPECT_FALSE(v.ok());
  EXPECT_FALSE(v.part_ok[0]);
  EXPECT_FALSE(v.part_ok[1]);
  EXPECT_FALSE(v.part_ok[2]);
  EXPECT_NE(v.reason.find("not finite"), std::string::npos) << v.reason;
  EXPECT_NE(v.reason.find("unit quaternion"), std::string::npos) << v.reason;
  // Refused parts keep the last accepted pose.
  EXPECT_EQ(v.accepted.head.p, r.spawn.head.p);
  EXPECT_EQ(v.accepted.left.q, r.spawn.left.q);
}

TEST(ServerAuthority, RefusesSpeedOverTheLimit) {
  Room r;
  // 0.5 m in one 60 Hz tick is 30 m/s: over the head's 10 m/s and the hands' 20 m/s.
  const AvatarPoses fast = r.moved({-0.5f, 0, 0});
  const InputVerdict v = check_input(r.world, r.me, r.spawn, fast, 1.0f / 60);
  EXPECT_FALSE(v.part_ok[0]);
  EXPECT_NE(v.reason.find("faster than 10 m/s"), std::string::npos) << v.reason;
  // The same move over 0.1 s is 5 m/s: fine.
  EXPECT_TRUE(check_input(r.world, r.me, r.spawn, fast, 0.1f).ok());
  // A long pause does not earn a teleport: elapsed is capped at max_elapsed (0.5 s).
  EXPECT_FALSE(check_input(r.world, r.me, r.spawn, r.moved({0, 0, 8.0f}), 30.0f).ok());
  // A hand alone may move faster than a head (15 m/s here).
  AvatarPoses hand = r.spawn;
  hand.right.p.z -= 0.25f;
  EXPECT_TRUE(check_input(r.world, r.me, r.spawn, hand, 1.0f / 60).ok());
}

TEST(ServerAuthority, RefusesPassingThroughAStationaryModel) {
  Room r;
  // 1.5 m in 0.3 s (5 m/s) but through the wall at x = 1.
  const AvatarPoses through = r.moved({1.5f, 0, 0});
  const InputVerdict v = check_input(r.world, r.me, r.spawn, through, 0.3f);
  EXPECT_FALSE(v.ok());
  EXPECT_FALSE(v.part_ok[0]);
  EXPECT_NE(v.reason.find("passes through 'wall'"), std::string::npos) << v.reason;
  EXPECT_EQ(v.accepted.head.p, r.spawn.head.p);
  // Up to the wall is fine; dynamic models and other avatars are not walls.
  EXPECT_TRUE(check_input(r.world, r.me, r.spawn, r.moved({0.6f, 0, 0}), 0.3f).ok());
  AvatarPoses through_ball = r.spawn;
  through_ball.right.p = {0.25f, 1.25f, -0.8f};  // the right hand sweeps through the ball
  const InputVerdict vb = check_input(r.world, r.me, r.spawn, through_ball, 0.3f);
  EXPECT_TRUE(vb.ok()) << vb.reason;
}

// A crowd (issue 11: every avatar at one spawn stands inside the others): the move is judged by
// the stationary models alone, so a wall behind 20 other heads still stops it (a ray cast among
// every model gave up after 16 movable hits and let it through), and the crowd itself does not.
TEST(ServerAuthority, ACrowdOnTheWayDoesNotHideAWall) {
  Room r;
  auto meshes = add_avatar_meshes(r.world);
  ASSERT_TRUE(meshes);
  for (int i = 0; i < 20; ++i) {
    const float x = 0.1f + 0.035f * static_cast<float>(i);  // heads all along the way to the wall
    ASSERT_TRUE(add_avatar(r.world, *meshes, "crowd" + std::to_string(i),
                           spawn_poses(Pose::translation({x, 1.7f, 0})), 0x0000ffffu));
  }
  r.world.commit();
  const InputVerdict v = check_input(r.world, r.me, r.spawn, r.moved({1.5f, 0, 0}), 0.3f);
  EXPECT_FALSE(v.part_ok[0]) << "the head passed through the wall behind the crowd";
  EXPECT_NE(v.reason.find("head: passes through"), std::string::npos) << v.reason;
  EXPECT_EQ(v.accepted.head.p, r.spawn.head.p);
  const InputVerdict in_crowd = check_input(r.world, r.me, r.spawn, r.moved({0.6f, 0, 0}), 0.3f);
  EXPECT_TRUE(in_crowd.ok()) << in_crowd.reason;
}

TEST(ServerAuthority, HandsStayWithinReachOfTheHead) {
  Room r;
  AvatarPoses far = r.spawn;
  far.left.p = r.spawn.head.p + Vec3{-1.3f, 0, 0};
  const InputVerdict v = check_input(r.world, r.me, r.spawn, far, 0.3f);
  EXPECT_TRUE(v.part_ok[0]);
  EXPECT_FALSE(v.part_ok[1]);
  EXPECT_TRUE(v.part_ok[2]);
  EXPECT_NE(v.reason.find("left hand: out of reach"), std::string::npos) << v.reason;
  // The head moving away without its hands leaves them out of reach too.
  AvatarPoses head_only = r.spawn;
  head_only.head.p.x -= 1.6f;
  const InputVerdict w = check_input(r.world, r.me, r.spawn, head_only, 0.3f);
  EXPECT_TRUE(w.part_ok[0]);
  EXPECT_FALSE(w.part_ok[1]);
  EXPECT_FALSE(w.part_ok[2]);
}

TEST(ServerAuthority, GrabNeedsReachSightAndNoOtherHolder) {
  Room r;
  // The right hand at spawn is at (0.25, 1.25, -0.3); the ball at (0.25, 1.25, -0.5).
  EXPECT_TRUE(command_grab(r.world, r.me, Part::RightHand, r.ball).ok);
  EXPECT_EQ(r.world.held_by(r.me.right), r.ball);
  // Someone else's hand cannot take it (even when in reach).
  ASSERT_TRUE(r.world.set_pose(r.other.left, Pose::translation({0.25f, 1.25f, -0.7f})));
  r.world.commit();
  const CommandVerdict second = command_grab(r.world, r.other, Part::LeftHand, r.ball);
  EXPECT_FALSE(second.ok);
  EXPECT_NE(second.reason.find("already held"), std::string::npos) << second.reason;
  EXPECT_EQ(second.code, proto::CommandCode::HeldByAnother);
  // Out of reach.
  const CommandVerdict far = command_grab(r.world, r.me, Part::LeftHand, r.hidden_ball);
  EXPECT_FALSE(far.ok);
  EXPECT_NE(far.reason.find("out of reach"), std::string::npos) << far.reason;
  EXPECT_EQ(far.code, proto::CommandCode::OutOfReach);
  // In reach of a hand through the wall, but the head cannot see it.
  ASSERT_TRUE(r.world.set_pose(r.me.left, Pose::translation({1.3f, 1.25f, -0.3f})));
  r.world.commit();
  const CommandVerdict hidden = command_grab(r.world, r.me, Part::LeftHand, r.hidden_ball);
  EXPECT_FALSE(hidden.ok);
  EXPECT_NE(hidden.reason.find("not in sight"), std::string::npos) << hidden.reason;
  EXPECT_EQ(hidden.code, proto::CommandCode::NotInSight);
  // Stationary models and heads are refused.
  EXPECT_EQ(command_grab(r.world, r.me, Part::RightHand, *r.world.find("wall")).code,
            proto::CommandCode::NotDynamic);
  EXPECT_EQ(command_grab(r.world, r.me, Part::Head, r.ball).code, proto::CommandCode::NoHand);
  EXPECT_EQ(command_grab(r.world, r.me, Part::RightHand, ModelId{}).code,
            proto::CommandCode::UnknownModel);
  // Another avatar's head around ours (two clients at one spawn point) hides nothing: only
  // stationary models do.
  {
    Room r2;
    ASSERT_TRUE(r2.world.set_pose(r2.other.head, r2.spawn.head));
    r2.world.commit();
    const CommandVerdict v = command_grab(r2.world, r2.me, Part::RightHand, r2.ball);
    EXPECT_TRUE(v.ok) << v.reason;
  }
  // The right hand holds the ball: it cannot take a second body, even one in reach and sight.
  ASSERT_TRUE(r.world.set_pose(r.hidden_ball, Pose::translation({0.45f, 1.25f, -0.3f})));
  r.world.commit();
  const CommandVerdict full = command_grab(r.world, r.me, Part::RightHand, r.hidden_ball);
  EXPECT_EQ(full.code, proto::CommandCode::HandFull) << full.reason;
}

TEST(ServerAuthority, ReleaseCapsTheThrow) {
  Room r;
  ASSERT_TRUE(command_grab(r.world, r.me, Part::RightHand, r.ball).ok);
  AuthorityLimits limits;
  limits.max_throw_speed = 4.0f;
  EXPECT_TRUE(command_release(r.world, r.me, Part::RightHand, {100, 0, 0}, limits).ok);
  EXPECT_FALSE(r.world.held_by(r.me.right));
  const auto info = r.world.info(r.ball);
  EXPECT_NEAR(glm::length(info->linear_velocity), 4.0f, 1e-4f);
  EXPECT_GT(info->linear_velocity.x, 0);
  // Nothing held: refused.
  EXPECT_EQ(command_release(r.world, r.me, Part::RightHand, {}, limits).code,
            proto::CommandCode::HandEmpty);
}

// The throw spike: inputs that arrive unevenly (none for three ticks, then four at once, as a
// busy browser or a congested link delivers them) move the kinematic hand four ticks' worth in
// one step, so the simulation's hand velocity, which a Release without a velocity used to
// throw with, is four times the hand's real speed. The estimate from the inputs' own
// timestamps is the real speed.
TEST(ServerAuthority, ReleaseThrowsWithTheTimestampedHandSpeedNotTheStepsSpike) {
  const float dt = 1.0f / 60;
  const Vec3 speed{0.5f, 0, 0};  // the hand really moves at 0.5 m/s
  auto carry = [&](Room& r, HandVelocity& hv) {
    EXPECT_TRUE(command_grab(r.world, r.me, Part::RightHand, r.ball).ok);
    Vec3 hand = r.spawn.right.p;
    for (int tick = 1; tick <= 24; ++tick) {
      hand += speed * dt;
      hv.add(1'000'000 + static_cast<std::uint64_t>(tick) * 16'667, hand,
             static_cast<float>(tick) * dt);
      // The inputs of ticks 1-3 arrive with tick 4's: the server sees the hand only then.
      if (tick % 4 == 0) {
        EXPECT_TRUE(r.world.set_kinematic_target(r.me.right, Pose{r.spawn.right.q, hand}));
      }
      r.world.step(dt);
    }
  };
  {
    Room r;
    HandVelocity hv;
    carry(r, hv);
    ASSERT_TRUE(command_release(r.world, r.me, Part::RightHand, {}).ok);
    const float v = glm::length(r.world.info(r.ball)->linear_velocity);
    EXPECT_GT(v, 3 * glm::length(speed)) << "the simulation's step velocity should show the spike";
  }
  Room r;
  HandVelocity hv;
  carry(r, hv);
  const Vec3 estimate = hv.estimate(10.0f, 24.0 * dt);
  EXPECT_NEAR(estimate.x, speed.x, 1e-3f);
  ASSERT_TRUE(command_release(r.world, r.me, Part::RightHand, {}, {}, estimate).ok);
  const Vec3 v = r.world.info(r.ball)->linear_velocity;
  EXPECT_NEAR(v.x, speed.x, 1e-3f);
  EXPECT_NEAR(v.y, 0.0f, 1e-3f);
}

TEST(ServerAuthority, StepTowardsGoesAtMostTheStep) {
  const Pose from = Pose::translation({0, 1, 0});
  const Pose near_goal{Quat::identity(), {0.1f, 1, 0}};
  EXPECT_EQ(step_towards(from, near_goal, 0.2f).p, near_goal.p);
  const Quat turned = *normalize(Quat{0.7071068f, 0, 0.7071068f, 0});
  const Pose far{turned, {2, 1, 0}};
  const Pose s = step_towards(from, far, 0.5f);
  EXPECT_NEAR(s.p.x, 0.5f, 1e-6f);
  EXPECT_NEAR(s.p.y, 1.0f, 1e-6f);
  EXPECT_NEAR(glm::length(glm::vec4(s.q.a, s.q.b, s.q.c, s.q.d)), 1.0f, 1e-6f);
  EXPECT_GT(s.q.c, 0.0f);  // a quarter of the way round, by nlerp
  EXPECT_LT(s.q.c, turned.c);
}

TEST(HandVelocity, SmoothsJitterIgnoresStaleSamplesAndCaps) {
  HandVelocity hv;  // 100 ms window
  EXPECT_EQ(hv.estimate(10, 1.0), Vec3(0));
  // A tracker at 90 Hz with +-2 ms of timestamp jitter and 1 mm of position noise, moving at
  // (1, 2, 0) m/s: the estimate is within 3 % of the speed.
  const Vec3 vel{1, 2, 0};
  std::uint64_t rng = 7;
  auto noise = [&rng] {
    rng = rng * 6364136223846793005ull + 1442695040888963407ull;
    return static_cast<float>((rng >> 40) & 0xffff) / 65535.0f * 2 - 1;  // [-1, 1]
  };
  for (int i = 0; i < 90; ++i) {
    const double t = i / 90.0 + 0.002 * noise();
    hv.add(static_cast<std::uint64_t>(5e6 + t * 1e6),
           vel * static_cast<float>(i / 90.0) + 0.001f * Vec3(noise(), noise(), noise()), 1.0);
  }
  EXPECT_LE(hv.samples(), 10u);  // only the last 100 ms
  EXPECT_NEAR(glm::length(hv.estimate(10, 1.0) - vel), 0, 0.03f * glm::length(vel));
  // A reordered or repeated input changes nothing.
  const Vec3 before = hv.estimate(10, 1.0);
  hv.add(5'500'000, Vec3(100, 0, 0), 1.0);
  EXPECT_EQ(hv.estimate(10, 1.0), before);
  // A burst of one position stamped far apart: still, whatever the arrival.
  HandVelocity still;
  for (int i = 0; i < 10; ++i)
    still.add(1000 + static_cast<std::uint64_t>(i) * 11'111, {1, 1, 1}, 1.0);
  EXPECT_LT(glm::length(still.estimate(10, 1.0)), 1e-6f);
  // 50 m/s is capped at the limit given.
  HandVelocity fast;
  fast.add(0, Vec3(0), 1.0);
  fast.add(20'000, Vec3(1, 0, 0), 1.0);
  EXPECT_NEAR(glm::length(fast.estimate(10, 1.0)), 10.0f, 1e-4f);
  // Nothing arrived for more than the window (the client's frames stalled): no speed known.
  EXPECT_NEAR(glm::length(fast.estimate(10, 1.09)), 10.0f, 1e-4f);
  EXPECT_EQ(fast.estimate(10, 1.2), Vec3(0));
  // Samples closer than 5 ms say nothing.
  HandVelocity close;
  close.add(0, Vec3(0), 1.0);
  close.add(1'000, Vec3(1, 0, 0), 1.0);
  EXPECT_EQ(close.estimate(10, 1.0), Vec3(0));
}

TEST(ServerAuthority, PushCapsTheImpulse) {
  Room r;
  AuthorityLimits limits;
  limits.max_push_impulse = 0.5f;
  const float mass = r.world.info(r.ball)->mass;
  ASSERT_GT(mass, 0);
  EXPECT_TRUE(command_push(r.world, r.me, Part::RightHand, r.ball, {0, 0, -1000}, limits).ok);
  const auto info = r.world.info(r.ball);
  EXPECT_NEAR(glm::length(info->linear_velocity), 0.5f / mass, 1e-3f * (0.5f / mass));
  const Vec3 nan{std::numeric_limits<float>::quiet_NaN(), 0, 0};
  EXPECT_EQ(command_push(r.world, r.me, Part::RightHand, r.ball, nan, limits).code,
            proto::CommandCode::NotFinite);
  EXPECT_EQ(command_push(r.world, r.me, Part::LeftHand, r.hidden_ball, {1, 0, 0}, limits).code,
            proto::CommandCode::OutOfReach);
}

TEST(ServerAuthority, AvatarComesAndGoes) {
  Room r;
  const std::size_t before = r.world.model_count();
  ASSERT_TRUE(command_grab(r.world, r.me, Part::RightHand, r.ball).ok);
  remove_avatar(r.world, r.me);
  EXPECT_EQ(r.world.model_count(), before - 3);
  EXPECT_FALSE(r.world.valid(r.me.head));
  r.world.commit();
  // The ball is free again.
  ASSERT_TRUE(r.world.set_pose(r.other.left, Pose::translation({0.25f, 1.25f, -0.7f})));
  r.world.commit();
  EXPECT_TRUE(command_grab(r.world, r.other, Part::LeftHand, r.ball).ok);
}

// ---- The walkable volume: a ceiling and the room's edges ----

scenes::SceneInfo one_spawn(const Vec3& head) {
  return {"test", {{"a", Pose::translation(head)}}};
}

// The default world with one avatar at `head` (looking down -z), committed.
struct DefaultRoom {
  World world;
  scenes::SceneInfo scene;
  AvatarIds me;
  AuthorityLimits limits;
  explicit DefaultRoom(const Vec3& head) {
    scene = *scenes::build_default_world(world);
    auto meshes = add_avatar_meshes(world);
    EXPECT_TRUE(meshes);
    me = *add_avatar(world, *meshes, "me", spawn_poses(Pose::translation(head)), 0xff0000ffu);
    world.commit();
    limits.walkable = walkable_volume(world, scene);
  }
};

// The avatar's poses with the head at `head` and the hands at their spawn offsets from it.
AvatarPoses standing_at(const Vec3& head) {
  return spawn_poses(Pose::translation(head));
}

TEST(ServerAuthority, WalkableVolumeIsTheStationaryBoundsUnderACeiling) {
  Room r;  // floor 10 x 10 m (top y = 0, 0.5 m thick), a wall 3 m high across x = 1
  const auto v = walkable_volume(r.world, one_spawn({0, 1.7f, 0}));
  ASSERT_TRUE(v);
  EXPECT_FLOAT_EQ(v->min.x, -5);
  EXPECT_FLOAT_EQ(v->max.x, 5);
  EXPECT_FLOAT_EQ(v->min.z, -5);
  EXPECT_FLOAT_EQ(v->max.z, 5);
  EXPECT_FLOAT_EQ(v->min.y, -0.5f);
  EXPECT_FLOAT_EQ(v->max.y, 3.0f - kHeadRadius);  // the wall's top, less a head's radius
  // A floor alone gives headroom above the highest spawn; a spawn outside grows the box.
  World flat;
  auto floor_mesh = flat.add_mesh("floor", *primitives::box({5, 0.25f, 5}));
  ASSERT_TRUE(flat.add_model({"floor",
                              *floor_mesh,
                              ModelKind::Stationary,
                              Pose::translation({0, -0.25f, 0}),
                              {},
                              Vec3(0),
                              Vec3(0)}));
  const auto f = walkable_volume(flat, one_spawn({7, 1.7f, 0}));
  ASSERT_TRUE(f);
  EXPECT_FLOAT_EQ(f->max.y, 1.7f + kMinHeadroom);
  EXPECT_GE(f->max.x, 7.0f);
  EXPECT_TRUE(f->contains({7, 1.7f, 0}));
  // Walls lower than a raised hand (2.5 m) still bound it: their top, not the headroom, stands.
  auto low_wall = flat.add_mesh("low_wall", *primitives::box({0.1f, 1.25f, 4}));
  ASSERT_TRUE(flat.add_model({"low_wall",
                              *low_wall,
                              ModelKind::Stationary,
                              Pose::translation({4, 1.25f, 0}),
                              {},
                              Vec3(0),
                              Vec3(0)}));
  const auto low = walkable_volume(flat, one_spawn({0, 1.7f, 0}));
  ASSERT_TRUE(low);
  EXPECT_FLOAT_EQ(low->max.y, 2.5f - kHeadRadius);
  // No spawn points: ServerCore's spawn at the origin, at eye height, is inside.
  EXPECT_TRUE(walkable_volume(flat, {"none", {}})->contains({0, scenes::kEyeHeight, 0}));
  // No stationary model: nothing to bound by.
  World empty;
  EXPECT_FALSE(walkable_volume(empty, one_spawn({0, 1.7f, 0})));
  // The default world: its 12 m room, its 3 m walls.
  DefaultRoom d({0, scenes::kEyeHeight, 0});
  ASSERT_TRUE(d.limits.walkable);
  EXPECT_FLOAT_EQ(d.limits.walkable->max.y, scenes::kWallHeight - kHeadRadius);
  EXPECT_GT(d.limits.walkable->max.x, scenes::kRoomHalf);
  EXPECT_LT(d.limits.walkable->max.x, scenes::kRoomHalf + 1.0f);
}

TEST(ServerAuthority, NoFlyingThroughTheCeiling) {
  DefaultRoom d({0, 2.0f, 0});
  const AvatarPoses start = standing_at({0, 2.0f, 0});
  // Straight up at 4 m/s: 2 m in 0.5 s, to y = 4 m, a metre over the walls.
  const AvatarPoses up = standing_at({0, 4.0f, 0});
  const InputVerdict v = check_input(d.world, d.me, start, up, 0.5f, d.limits);
  EXPECT_FALSE(v.part_ok[0]);
  EXPECT_NE(v.reason.find("head: above the ceiling"), std::string::npos) << v.reason;
  EXPECT_EQ(v.accepted.head.p, start.head.p);
  // Without the volume the same flight was obeyed (what this test guards against).
  EXPECT_TRUE(check_input(d.world, d.me, start, up, 0.5f).part_ok[0]);
  // A hand raised above the ceiling is refused; the head stays obeyed.
  AvatarPoses reach = start;
  reach.right.p = start.head.p + Vec3(0.1f, 1.0f, 0);  // y 3.0: over the 2.88 m ceiling
  const InputVerdict h = check_input(d.world, d.me, start, reach, 0.2f, d.limits);
  EXPECT_TRUE(h.part_ok[0]);
  EXPECT_FALSE(h.part_ok[2]);
  EXPECT_NE(h.reason.find("right hand: above the ceiling"), std::string::npos) << h.reason;
}

TEST(ServerAuthority, NoFlyingOverTheWall) {
  // Under the ceiling near the east wall, rising over it in one move and in small ones.
  const float x0 = scenes::kRoomHalf - 0.4f;
  DefaultRoom d({x0, 2.85f, 0});
  const AvatarPoses start = standing_at({x0, 2.85f, 0});
  const AvatarPoses over = standing_at({scenes::kRoomHalf + 1.0f, 3.5f, 0});
  const InputVerdict v = check_input(d.world, d.me, start, over, 0.5f, d.limits);
  EXPECT_FALSE(v.part_ok[0]) << "flew over the wall";
  EXPECT_TRUE(check_input(d.world, d.me, start, over, 0.5f).part_ok[0])
      << "the wall alone stopped it: the test no longer covers the ceiling";
  // Creeping towards the wall and up from 2 m, 2 cm and 5 cm a tick: the head is held under the
  // ceiling and inside the wall, never above or beyond them.
  AvatarPoses at = standing_at({x0, 2.0f, 0});
  for (int i = 0; i < 120; ++i) {
    AvatarPoses next = at;
    for (Part p : {Part::Head, Part::LeftHand, Part::RightHand}) next[p].p += Vec3(0.02f, 0.05f, 0);
    at = check_input(d.world, d.me, at, next, 1.0f / 60, d.limits).accepted;
  }
  EXPECT_LE(at.head.p.y, d.limits.walkable->max.y);
  EXPECT_LT(at.head.p.x, scenes::kRoomHalf) << "the head left the room";
}

TEST(ServerAuthority, NoLeavingTheBoundsAtSpeed) {
  // The test room has no wall on the west: only the volume's edge (the floor's, x = -5) stops it.
  Room r;
  AuthorityLimits limits;
  limits.walkable = walkable_volume(r.world, one_spawn({0, 1.7f, 0}));
  const AvatarPoses edge = r.moved({-4.7f, 0, 0});
  // 4.5 m in 0.5 s (9 m/s, under the head's 10 m/s): off the floor's edge.
  const InputVerdict v = check_input(r.world, r.me, edge, r.moved({-9.2f, 0, 0}), 0.5f, limits);
  EXPECT_FALSE(v.part_ok[0]);
  EXPECT_NE(v.reason.find("head: outside the walkable volume"), std::string::npos) << v.reason;
  EXPECT_EQ(v.accepted.head.p, edge.head.p);
  // Out along z (4 m/s) too; up to the edge is fine.
  const AvatarPoses south = r.moved({0, 0, 4.0f});
  EXPECT_FALSE(check_input(r.world, r.me, south, r.moved({0, 0, 6.0f}), 0.5f, limits).part_ok[0]);
  EXPECT_TRUE(check_input(r.world, r.me, edge, r.moved({-4.9f, 0, 0}), 0.1f, limits).part_ok[0]);
}

TEST(ServerAuthority, NormalWalkingIsNeverCorrected) {
  // 20 s at 60 Hz in the default world: a 4 m circle at 1.4 m/s with a bobbing head and
  // swinging hands, a crouch to the floor and a stretch to the ceiling.
  DefaultRoom d({4.0f, scenes::kEyeHeight, 0});
  AvatarPoses at = standing_at({4.0f, scenes::kEyeHeight, 0});
  int refused = 0;
  std::string first;
  for (int i = 1; i <= 1200; ++i) {
    const float t = static_cast<float>(i) / 60;
    const float a = 1.4f / 4.0f * t;
    float y = scenes::kEyeHeight + 0.04f * std::sin(2 * 3.14159f * 2 * t);
    if (t > 8 && t < 10) y -= 1.0f * std::sin(3.14159f * (t - 8) / 2);  // crouch to 0.7 m
    AvatarPoses next = standing_at({4.0f * std::cos(a), y, 4.0f * std::sin(a)});
    const float swing = 0.3f * std::sin(2 * 3.14159f * t);
    next.left.p.z += swing;
    next.right.p.z -= swing;
    if (t > 14 && t < 16) {  // the right hand up, to 1.1 m above the head, and back
      const float w = std::sin(3.14159f * (t - 14) / 2);
      next.right.p += w * (next.head.p + Vec3(0.2f, 1.1f, 0) - next.right.p);
    }
    const InputVerdict v = check_input(d.world, d.me, at, next, 1.0f / 60, d.limits);
    if (!v.ok() && refused++ == 0) first = "t " + std::to_string(t) + ": " + v.reason;
    at = v.accepted;
  }
  EXPECT_EQ(refused, 0) << first;
}

}  // namespace
