// The simulation against physics: free fall, bounce, tunnelling, stacking, friction on a slope,
// energy, sleeping and waking, kinematic pushing, grab and throw, determinism and snapshots.
#include <cmath>

#include <gtest/gtest.h>
#include <glm/geometric.hpp>

#include "physics_helpers.hpp"
#include "vw/geometry/primitives.hpp"
#include "vw/geometry/rotation.hpp"
#include "vw/world/scenes.hpp"
#include "vw/world/world.hpp"

using vw::ModelDef;
using vw::ModelKind;
using vw::Pose;
using vw::Quat;
using vw::Vec3;
using vw::World;

namespace {

constexpr float kDt = 1.0f / 60.0f;
constexpr float kG = 9.81f;

vw::MeshId box_mesh(World& w, Vec3 half, const char* name) {
  return *w.add_mesh(name, *vw::primitives::box(half));
}
vw::MeshId ball_mesh(World& w, float r) {
  return *w.add_mesh("ball", *vw::primitives::ico_sphere(r, 3));
}

// A floor slab whose top is at y = 0.
void add_floor(World& w, float friction = 0.6f, float restitution = 0.0f) {
  ModelDef d;
  d.name = "floor";
  d.mesh = box_mesh(w, {20, 0.5f, 20}, "floor");
  d.kind = ModelKind::Stationary;
  d.pose = Pose::translation({0, -0.5f, 0});
  d.material.friction = friction;
  d.material.restitution = restitution;
  ASSERT_TRUE(w.add_model(d).has_value());
}

vw::ModelId add(World& w, const std::string& name, vw::MeshId mesh, Pose pose,
                ModelKind kind = ModelKind::Dynamic, float restitution = 0.0f,
                float friction = 0.6f) {
  return vw::physics_test::add_model(w, name, mesh, pose, kind, restitution, friction);
}

Vec3 pos(const World& w, vw::ModelId id) {
  return w.info(id)->pose.p;
}

double energy(const World& w, const std::vector<vw::ModelId>& ids) {
  double e = 0;
  for (auto id : ids) {
    const auto i = *w.info(id);
    if (i.kind != ModelKind::Dynamic) continue;
    // Translational + potential; rotational bounded via |w|^2 times a generous inertia.
    e += 0.5 * i.mass * glm::dot(i.linear_velocity, i.linear_velocity) + i.mass * kG * i.pose.p.y;
  }
  return e;
}

}  // namespace

TEST(Dynamics, FreeFallFollowsTheParabola) {
  World w;
  add_floor(w);
  const float y0 = 20.0f;
  auto ball = add(w, "ball", ball_mesh(w, 0.2f), Pose::translation({0, y0, 0}));
  for (int i = 1; i <= 100; ++i) {
    w.step(kDt);
    const float t = static_cast<float>(i) * kDt;
    const float exact = y0 - 0.5f * kG * t * t;
    const float fallen = y0 - exact;
    EXPECT_NEAR(pos(w, ball).y, exact, 0.01f * fallen + 1e-4f) << "t=" << t;
  }
}

TEST(Dynamics, BallReboundsToRestitutionSquaredOfItsHeight) {
  for (float e : {0.5f, 0.8f}) {
    World w;
    add_floor(w, 0.6f, 0.0f);
    const float r = 0.1f, h = 1.0f;
    auto ball =
        add(w, "ball", ball_mesh(w, r), Pose::translation({0, h + r, 0}), ModelKind::Dynamic, e);
    float lowest = 1e9f, peak = 0;
    bool bounced = false;
    for (int i = 0; i < 240; ++i) {
      w.step(kDt);
      const auto info = *w.info(ball);
      const float y = info.pose.p.y - r;
      if (!bounced) {
        lowest = std::min(lowest, y);
        if (info.linear_velocity.y > 0) bounced = true;
      } else {
        peak = std::max(peak, y);
        if (info.linear_velocity.y < 0) break;
      }
    }
    ASSERT_TRUE(bounced);
    EXPECT_GT(lowest, -0.01f) << "the ball sank into the floor";
    EXPECT_NEAR(peak, e * e * h, 0.05f * e * e * h) << "restitution " << e;
  }
}

TEST(Dynamics, FastBoxDoesNotTunnelThroughAThinWall) {
  World w;
  add_floor(w);
  ModelDef wall;
  wall.name = "wall";
  wall.mesh = box_mesh(w, {0.005f, 2, 3}, "thin");  // 1 cm thick
  wall.kind = ModelKind::Stationary;
  wall.pose = Pose::translation({3, 2, 0});
  ASSERT_TRUE(w.add_model(wall).has_value());
  auto box = add(w, "box", box_mesh(w, {0.1f, 0.1f, 0.1f}, "small"), Pose::translation({0, 1, 0}),
                 ModelKind::Dynamic, 0.2f);
  ASSERT_TRUE(w.set_velocity(box, {30, 0, 0}, {0, 0, 0}).has_value());
  for (int i = 0; i < 120; ++i) {
    w.step(kDt);
    ASSERT_LT(pos(w, box).x, 3.0f) << "tunnelled at step " << i;
  }
}

TEST(Dynamics, StackOfFiveBoxesStaysPut) {
  World w;
  add_floor(w);
  const auto mesh = box_mesh(w, {0.25f, 0.25f, 0.25f}, "crate");
  std::vector<vw::ModelId> boxes;
  for (int i = 0; i < 5; ++i) {
    boxes.push_back(add(w, "crate" + std::to_string(i), mesh,
                        Pose::translation({0, 0.25f + 0.5f * static_cast<float>(i), 0})));
  }
  std::vector<Vec3> start;
  for (auto b : boxes) start.push_back(pos(w, b));
  for (int i = 0; i < 600; ++i) w.step(kDt);
  for (std::size_t i = 0; i < boxes.size(); ++i) {
    EXPECT_LT(glm::distance(pos(w, boxes[i]), start[i]), 0.001f) << "box " << i;
  }
  EXPECT_TRUE(w.info(boxes.back())->sleeping);
}

TEST(Dynamics, BoxOnASlopeSlidesOrSticksAsItsFrictionSays) {
  const float slope = vw::radians(20);  // tan 20 = 0.364
  for (float mu : {0.2f, 0.6f}) {
    World w;
    ModelDef ramp;
    ramp.name = "ramp";
    ramp.mesh = box_mesh(w, {5, 0.5f, 2}, "ramp");
    ramp.kind = ModelKind::Stationary;
    ramp.pose = Pose{*vw::from_axis_angle({0, 0, 1}, slope), {0, 0, 0}};
    ramp.material.friction = mu;
    ASSERT_TRUE(w.add_model(ramp).has_value());
    // On the ramp's top face, 0.25 m half-size box, same orientation.
    const Pose on_top = ramp.pose * Pose::translation({0, 0.5f + 0.25f, 0});
    auto box = add(w, "box", box_mesh(w, {0.25f, 0.25f, 0.25f}, "b"), on_top, ModelKind::Dynamic,
                   0.0f, mu);
    for (int i = 0; i < 120; ++i) w.step(kDt);
    const float moved = glm::distance(pos(w, box), on_top.p);
    if (mu < std::tan(slope)) {
      // a = g (sin - mu cos): after 2 s, d = a t^2 / 2
      const float a = kG * (std::sin(slope) - mu * std::cos(slope));
      EXPECT_NEAR(moved, 0.5f * a * 4.0f, 0.15f * 0.5f * a * 4.0f) << "mu " << mu;
    } else {
      EXPECT_LT(moved, 0.01f) << "mu " << mu;
    }
  }
}

TEST(Dynamics, EnergyNeverGrowsWithoutInput) {
  World w;
  add_floor(w, 0.5f, 0.3f);
  std::vector<vw::ModelId> ids;
  const auto box = box_mesh(w, {0.2f, 0.2f, 0.2f}, "b");
  const auto ball = ball_mesh(w, 0.2f);
  for (int i = 0; i < 20; ++i) {
    const float x = static_cast<float>(i % 5) * 0.5f - 1.0f;
    const float y = 0.5f + static_cast<float>(i / 5) * 0.7f;
    ids.push_back(add(w, "m" + std::to_string(i), i % 2 ? box : ball,
                      Pose{*vw::from_axis_angle({1, 1, 0}, 0.3f * static_cast<float>(i)),
                           {x, y, 0.1f * static_cast<float>(i)}},
                      ModelKind::Dynamic, 0.3f, 0.5f));
  }
  double last = energy(w, ids);
  for (int i = 0; i < 600; ++i) {
    w.step(kDt);
    const double e = energy(w, ids);
    // Rotational energy is not counted, so allow a little room as it converts back.
    EXPECT_LE(e, last + 0.02 * std::fabs(last) + 0.05) << "step " << i;
    last = std::min(last, e);
  }
}

TEST(Dynamics, BodyAtRestSleepsAndWakesWhenHit) {
  World w;
  add_floor(w);
  auto box =
      add(w, "box", box_mesh(w, {0.25f, 0.25f, 0.25f}, "b"), Pose::translation({0, 0.25f, 0}));
  bool slept = false;
  for (int i = 0; i < 120 && !slept; ++i) {
    w.step(kDt);
    for (auto id : w.slept()) slept |= id == box;
  }
  ASSERT_TRUE(slept);
  EXPECT_TRUE(w.info(box)->sleeping);
  for (int i = 0; i < 10; ++i) w.step(kDt);
  EXPECT_TRUE(w.moved().empty()) << "a sleeping world moves nothing";
  auto ball = add(w, "ball", ball_mesh(w, 0.1f), Pose::translation({0, 1.0f, 0}));
  bool woke = false;
  for (int i = 0; i < 60 && !woke; ++i) {
    w.step(kDt);
    for (auto id : w.woke()) woke |= id == box;
  }
  EXPECT_TRUE(woke);
  (void)ball;
}

TEST(Dynamics, KinematicPusherMovesDynamicBox) {
  World w;
  add_floor(w);
  auto box =
      add(w, "box", box_mesh(w, {0.25f, 0.25f, 0.25f}, "b"), Pose::translation({0, 0.25f, 0}));
  auto pusher = add(w, "pusher", box_mesh(w, {0.1f, 0.3f, 0.5f}, "p"),
                    Pose::translation({-1, 0.35f, 0}), ModelKind::Kinematic);
  for (int i = 0; i < 120; ++i) {
    const float x = -1.0f + 1.0f * static_cast<float>(i + 1) * kDt;  // 1 m/s
    ASSERT_TRUE(w.set_kinematic_target(pusher, Pose::translation({x, 0.35f, 0})).has_value());
    w.step(kDt);
  }
  EXPECT_NEAR(pos(w, pusher).x, 1.0f, 1e-5);
  EXPECT_GT(pos(w, box).x, 0.5f) << "the box was pushed";
  EXPECT_LT(pos(w, box).x - pos(w, pusher).x, 0.5f);
}

TEST(Dynamics, GrabCarriesAndThrowsWithTheHandsVelocity) {
  World w;
  add_floor(w);
  auto ball = add(w, "ball", ball_mesh(w, 0.05f), Pose::translation({0, 1.0f, 0}));
  vw::ModelDef hd;
  hd.name = "hand";
  hd.mesh = *w.add_mesh("hand", *vw::primitives::ico_sphere(0.04f, 1));
  hd.kind = ModelKind::Kinematic;
  hd.pose = Pose::translation({0, 1.1f, 0});
  auto hand = *w.add_model(hd);
  ASSERT_TRUE(w.grab(hand, ball).has_value());
  EXPECT_FALSE(w.grab(hand, *w.find("floor")).has_value());
  for (int i = 0; i < 30; ++i) {
    const float x = 2.0f * static_cast<float>(i + 1) * kDt;  // 2 m/s along x
    ASSERT_TRUE(w.set_kinematic_target(hand, Pose::translation({x, 1.1f, 0})).has_value());
    w.step(kDt);
  }
  EXPECT_NEAR(pos(w, ball).x, pos(w, hand).x, 0.02f);
  EXPECT_NEAR(pos(w, ball).y, 1.0f, 0.02f) << "held against gravity";
  ASSERT_TRUE(w.release(hand).has_value());
  EXPECT_NEAR(w.info(ball)->linear_velocity.x, 2.0f, 0.05f);
  EXPECT_FALSE(w.release(hand).has_value());
  w.step(kDt);
  EXPECT_GT(pos(w, ball).x, pos(w, hand).x);
}

TEST(Dynamics, DeterministicAndSnapshotRestoreContinuesBitIdentically) {
  auto build = [](World& w) {
    add_floor(w, 0.5f, 0.2f);
    const auto box = box_mesh(w, {0.2f, 0.15f, 0.1f}, "b");
    const auto ball = ball_mesh(w, 0.15f);
    for (int i = 0; i < 30; ++i) {
      const float x = static_cast<float>(i % 6) * 0.45f - 1.2f;
      add(w, "m" + std::to_string(i), i % 3 ? box : ball,
          Pose{*vw::from_axis_angle({0.3f, 1, 0.2f}, 0.7f * static_cast<float>(i)),
               {x, 0.4f + 0.5f * static_cast<float>(i / 6), 0.05f * static_cast<float>(i)}},
          ModelKind::Dynamic, 0.2f, 0.5f);
    }
  };
  World a, b;
  build(a);
  build(b);
  vw::WorldSnapshot mid;
  std::vector<std::uint64_t> hashes;
  for (int i = 0; i < 300; ++i) {
    a.step(kDt);
    b.step(kDt);
    ASSERT_EQ(a.state_hash(), b.state_hash()) << "step " << i;
    if (i >= 150) hashes.push_back(a.state_hash());
    if (i == 149) mid = a.snapshot();
  }
  ASSERT_TRUE(b.restore(mid).has_value());
  EXPECT_EQ(b.tick(), 150u);
  for (std::size_t i = 0; i < hashes.size(); ++i) {
    b.step(kDt);
    ASSERT_EQ(b.state_hash(), hashes[i]) << "after restore, step " << i;
  }
  vw::WorldSnapshot broken = mid;
  broken.bytes.resize(broken.bytes.size() / 2);
  EXPECT_FALSE(b.restore(broken).has_value());
  EXPECT_EQ(b.state_hash(), hashes.back()) << "a failed restore changes nothing";
}

TEST(Dynamics, NonCoherentMeshIsRefusedAsDynamic) {
  World w;
  auto plane = w.add_mesh("sheet", *vw::primitives::plane(1, 1, 2));
  ASSERT_TRUE(plane.has_value());
  ModelDef d;
  d.name = "sheet";
  d.mesh = *plane;
  d.kind = ModelKind::Dynamic;
  auto id = w.add_model(d);
  ASSERT_FALSE(id.has_value());
  EXPECT_NE(id.error().message.find("not closed"), std::string::npos) << id.error().message;
  d.kind = ModelKind::Stationary;
  EXPECT_TRUE(w.add_model(d).has_value());
}

TEST(Dynamics, StepOutputsAndIds) {
  World w;
  add_floor(w);
  const auto mesh = box_mesh(w, {0.1f, 0.1f, 0.1f}, "b");
  auto a = add(w, "a", mesh, Pose::translation({0, 0.3f, 0}));
  w.step(kDt);
  EXPECT_EQ(w.moved().size(), 1u);
  bool begun = false;
  for (int i = 0; i < 60; ++i) {
    w.step(kDt);
    for (const auto& e : w.contacts_begun()) begun |= e.a == a || e.b == a;
  }
  EXPECT_TRUE(begun);
  ASSERT_TRUE(w.remove_model(a).has_value());
  EXPECT_FALSE(w.valid(a));
  auto b = add(w, "b", mesh, Pose::translation({0, 0.3f, 0}));
  EXPECT_EQ(b.index, a.index) << "slot reused";
  EXPECT_NE(b.generation, a.generation) << "with a new generation";
  EXPECT_FALSE(w.set_pose(a, Pose{}).has_value()) << "stale id refused";
  EXPECT_EQ(vw::ModelId::unpack(b.pack()), b);
}

// Determinism, as the issue asks: two runs of the default world for 10 s give identical hashes
// at every step, also when Embree builds its trees with another number of threads.
TEST(Dynamics, DefaultWorldIsDeterministicForTenSeconds) {
  vw::WorldDef one, two;
  one.threads = 1;
  two.threads = 2;
  World a(one), b(two);
  ASSERT_TRUE(vw::scenes::build_default_world(a).has_value());
  ASSERT_TRUE(vw::scenes::build_default_world(b).has_value());
  // Something to make the world move: a box dropped onto the table, a ball rolled.
  for (World* w : {&a, &b}) {
    const auto ids = w->models();
    int pushed = 0;
    for (auto id : ids) {
      const auto info = *w->info(id);
      if (info.kind != ModelKind::Dynamic || pushed >= 6) continue;
      ASSERT_TRUE(
          w->set_velocity(id, {1.5f - 0.5f * static_cast<float>(pushed), 2.0f, 0.7f}, {0, 3, 0})
              .has_value());
      ++pushed;
    }
  }
  std::size_t moved = 0;
  for (int i = 0; i < 600; ++i) {
    a.step(kDt);
    b.step(kDt);
    ASSERT_EQ(a.state_hash(), b.state_hash()) << "step " << i;
    moved += a.moved().size();
  }
  EXPECT_GT(moved, 600u) << "the pushed bodies moved for many steps";
}
