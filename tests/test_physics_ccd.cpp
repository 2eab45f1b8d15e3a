// Continuous collision: bodies of every shape, at speeds up to the engine's cap, at 30, 60 and
// 90 Hz and at many start phases within a tick, never end a tick past a 1 cm wall or floor, nor
// through another dynamic body; a thin plank spinning fast against a wall neither passes it nor
// gains energy.
#include <cmath>
#include <cstdio>  // the failing cases, one a line
#include <initializer_list>
#include <iterator>
#include <string>
#include <vector>

#include <gtest/gtest.h>
#include <glm/geometric.hpp>

#include "physics_helpers.hpp"
#include "vw/geometry/quaternion.hpp"

namespace {

using namespace vw;
using physics_test::add_model;
using physics_test::add_slab;
using physics_test::ball_mesh;
using physics_test::box_mesh;

constexpr float kWallX = 3.0f;       // the wall's front face (facing -x)
constexpr float kWallThick = 0.01f;  // 1 cm
constexpr float kMaxSpin = 100.0f;   // rad/s: the engine's angular cap
constexpr float kPhases[] = {0.0f, 0.17f, 0.29f, 0.41f, 0.5f, 0.62f, 0.73f, 0.86f, 0.96f};

// Largest world x of the model's vertices.
float max_x(const World& w, ModelId id) {
  const auto i = *w.info(id);
  float m = -1e30f;
  for (const Vec3& v : w.mesh(i.mesh)->vertices) m = std::max(m, i.pose.apply(v).x);
  return m;
}

struct Shot {
  const char* shape;
  float size;  // half extent or radius
  Quat q;
  Vec3 spin;
};

const Shot kShots[] = {
    {"box", 0.05f, Quat::identity(), Vec3(0.0f)},
    {"box", 0.05f, normalize_fast(Quat{0.8f, 0.3f, 0.4f, 0.2f}), Vec3(0.0f)},
    {"box", 0.05f, Quat::identity(), Vec3(0, 40, 25)},
    {"plank", 0.3f, normalize_fast(Quat{0.9f, 0.1f, 0.4f, 0.0f}), Vec3(3, 20, 0)},
    {"ball", 0.05f, Quat::identity(), Vec3(0.0f)},
};
constexpr int kShotCount = static_cast<int>(std::size(kShots));
// From a walking pace to the engine's cap (WorldDef::max_linear_speed).
constexpr float kSpeeds[] = {1.0f, 3.0f, 10.0f, 25.0f, 50.0f, 75.0f, 100.0f};
constexpr int kSpeedCount = static_cast<int>(std::size(kSpeeds));
constexpr int kPhaseCount = static_cast<int>(std::size(kPhases));

MeshId shot_mesh(World& w, const Shot& s) {
  const std::string shape = s.shape;
  return shape == "ball"    ? ball_mesh(w, s.size)
         : shape == "plank" ? box_mesh(w, {s.size, 0.05f, 0.01f}, "plank")
                            : box_mesh(w, Vec3(s.size), "box");
}

std::string describe(const Shot& s, float speed, float hz, float phase) {
  return std::string(s.shape) + " at " + std::to_string(speed) + " m/s, " + std::to_string(hz) +
         " Hz, phase " + std::to_string(phase) + ", spin " + std::to_string(glm::length(s.spin));
}

void expect_none_failed(const std::vector<std::string>& failed, int cases) {
  EXPECT_TRUE(failed.empty()) << failed.size() << " of " << cases
                              << " cases, the first: " << (failed.empty() ? "" : failed.front())
                              << "; the last: " << (failed.empty() ? "" : failed.back());
  for (const std::string& f : failed) std::printf("%s\n", f.c_str());
}

// The cases of `shots` x kSpeeds x kPhases that end a tick past a 1 cm wall, one a line.
std::vector<std::string> through_wall(float hz, int& cases) {
  const float dt = 1.0f / hz;
  std::vector<std::string> failed;
  for (float speed : kSpeeds) {
    for (float phase : kPhases) {
      for (const Shot& s : kShots) {
        World w;
        add_slab(w, "floor", {20, 0.5f, 20}, {0, -0.5f, 0});
        add_slab(w, "wall", {kWallThick / 2, 2, 3}, {kWallX + kWallThick / 2, 2, 0});
        // The gap to the wall at the start: whole ticks of flight plus the phase.
        const float gap = (4.0f + phase) * speed * dt;
        const Vec3 start{kWallX - gap - s.size, 1.0f, 0.0f};
        auto id = add_model(w, "shot", shot_mesh(w, s), Pose{s.q, start}, ModelKind::Dynamic, 0.2f);
        EXPECT_TRUE(w.set_velocity(id, {speed, 0, 0}, s.spin).has_value());
        const std::string what = describe(s, speed, hz, phase);
        for (int i = 0; i < static_cast<int>(0.5f * hz) + 6; ++i) {
          w.step(dt);
          // Past the wall's far face while in front of it (not around its end).
          if (max_x(w, id) >= kWallX + kWallThick && std::fabs(w.info(id)->pose.p.z) < 2.5f) {
            failed.push_back(what + ": through the wall at step " + std::to_string(i));
            break;
          }
          if (w.info(id)->pose.p.y <= -0.01f) {
            failed.push_back(what + ": through the floor at step " + std::to_string(i));
            break;
          }
        }
        ++cases;
      }
    }
  }
  return failed;
}

// Thrown down onto a 1 cm floor, without gravity (so the speed at the floor is the speed
// given): the cases where a vertex ends a tick below the floor's underside.
std::vector<std::string> through_floor(float hz, int& cases) {
  std::vector<std::string> failed;
  for (float speed : kSpeeds) {
    for (float phase : kPhases) {
      for (const Shot& s : kShots) {
        World w(WorldDef{.gravity = Vec3(0.0f)});
        add_slab(w, "floor", {3, kWallThick / 2, 3}, {0, -kWallThick / 2, 0});
        const Vec3 start{0, 0.3f + (3 + phase) * speed / hz, 0};
        auto id = add_model(w, "shot", shot_mesh(w, s), Pose{s.q, start}, ModelKind::Dynamic, 0.3f);
        EXPECT_TRUE(w.set_velocity(id, {0, -speed, 0}, s.spin).has_value());
        const std::string what = describe(s, speed, hz, phase);
        for (int i = 0; i < static_cast<int>(0.3f * hz) + 6; ++i) {
          w.step(1.0f / hz);
          const auto info = *w.info(id);
          float lowest = 1e30f;
          for (const Vec3& v : w.mesh(info.mesh)->vertices) {
            lowest = std::min(lowest, info.pose.apply(v).y);
          }
          if (lowest <= -kWallThick && std::fabs(info.pose.p.x) < 2.5f &&
              std::fabs(info.pose.p.z) < 2.5f) {
            failed.push_back(what + ": through the floor at step " + std::to_string(i));
            break;
          }
        }
        ++cases;
      }
    }
  }
  return failed;
}

class PhysicsCcdRate : public ::testing::TestWithParam<float> {};

TEST_P(PhysicsCcdRate, NoShapeAtAnySpeedOrPhaseEndsATickPastAThinWall) {
  int cases = 0;
  const auto failed = through_wall(GetParam(), cases);
  EXPECT_EQ(cases, kSpeedCount * kPhaseCount * kShotCount);
  expect_none_failed(failed, cases);
}

TEST_P(PhysicsCcdRate, NoShapeAtAnySpeedOrPhaseEndsATickBelowAThinFloor) {
  int cases = 0;
  const auto failed = through_floor(GetParam(), cases);
  EXPECT_EQ(cases, kSpeedCount * kPhaseCount * kShotCount);
  expect_none_failed(failed, cases);
}

INSTANTIATE_TEST_SUITE_P(Physics, PhysicsCcdRate, ::testing::Values(30.0f, 60.0f, 90.0f));

// A thin plank spinning about y at each of `spins` (rad/s) against a 1 cm wall.
void spin_against_wall(std::initializer_list<float> spins) {
  for (float hz : {30.0f, 60.0f, 90.0f}) {
    for (float spin : spins) {
      for (float phase : {0.0f, 0.15f, 0.3f, 0.45f, 0.6f, 0.75f, 0.9f}) {
        World w(WorldDef{.gravity = Vec3(0.0f)});
        add_slab(w, "wall", {kWallThick / 2, 2, 3}, {kWallX + kWallThick / 2, 1, 0}, 0.5f);
        const Vec3 half{0.5f, 0.05f, 0.01f};  // a 1 m plank, 2 cm thick
        // Spinning about y, its centre 0.3 m from the wall: its ends would sweep through the
        // wall's plane every half turn. It starts clear of the wall, turned from z by less than
        // asin(0.3 / 0.5), at a phase of the tick before an end reaches the wall.
        const float clear = std::asin(0.3f / 0.5f);
        const float turn = std::min(spin / hz, clear);
        const Quat q = from_unit_axis_angle({0, 1, 0}, 1.5707963f + clear - (phase + 0.05f) * turn);
        auto plank = add_model(w, "plank", box_mesh(w, half, "plank"),
                               Pose{q, Vec3(kWallX - 0.3f, 1, 0)}, ModelKind::Dynamic, 0.5f);
        EXPECT_TRUE(w.set_velocity(plank, {1, 0, 0}, {0, spin, 0}).has_value());
        const auto i0 = *w.info(plank);
        const float m = i0.mass;
        const float iy = m / 3 * (half.x * half.x + half.z * half.z);
        const double e0 = 0.5 * m * 1.0 + 0.5 * iy * spin * spin;
        const std::string what = std::to_string(hz) + " Hz, " + std::to_string(spin) +
                                 " rad/s, phase " + std::to_string(phase);
        bool struck = false;
        for (int i = 0; i < static_cast<int>(hz); ++i) {
          w.step(1.0f / hz);
          struck |= w.info(plank)->linear_velocity.x < 0.5f;
          const auto s = *w.info(plank);
          // Past the wall while in front of it (a glancing hit may send it round the end).
          if (std::fabs(s.pose.p.z) < 3.0f - half.x) {
            EXPECT_LT(max_x(w, plank), kWallX + kWallThick) << what << ", step " << i;
          }
          const Vec3 moments =
              m / 3 *
              Vec3(half.y * half.y + half.z * half.z, half.x * half.x + half.z * half.z,
                   half.x * half.x + half.y * half.y);
          const Vec3 wb = glm::transpose(to_matrix(s.pose.q)) * s.angular_velocity;
          const double e = 0.5 * m * glm::dot(s.linear_velocity, s.linear_velocity) +
                           0.5 * glm::dot(wb, moments * wb);
          EXPECT_LE(e, e0 * 1.01) << what << ", step " << i;
        }
        EXPECT_TRUE(struck) << what << ": never reached the wall";
      }
    }
  }
}

// Up to the engine's angular cap: at 30 Hz the cap turns the plank 190 degrees a tick. An
// impact's impulse uses the inertia at the time of impact and restitution the step's end pose,
// else the wall added 2 % to its energy.
TEST(PhysicsCcd, SpinningPlankNeitherPassesAWallNorGainsEnergy) {
  spin_against_wall({20.0f, 50.0f, kMaxSpin});
}

TEST(PhysicsCcd, FastBodyDoesNotPassThroughADynamicOne) {
  for (float hz : {30.0f, 60.0f, 90.0f}) {
    for (float speed : {30.0f, 100.0f}) {
      for (float phase : kPhases) {
        for (float offset : {0.0f, 0.02f, 0.06f}) {
          World w(WorldDef{.gravity = Vec3(0.0f)});
          const MeshId cube = box_mesh(w, Vec3(0.05f), "cube");
          const float gap = (3 + phase) * speed / hz;
          auto target =
              add_model(w, "target", cube, Pose::translation({0, 1, 0}), ModelKind::Dynamic);
          auto bullet = add_model(w, "bullet", cube, Pose::translation({-0.1f - gap, 1, offset}),
                                  ModelKind::Dynamic);
          ASSERT_TRUE(w.set_velocity(bullet, {speed, 0, 0}, {0, 0, 0}).has_value());
          for (int i = 0; i < 8; ++i) {
            w.step(1.0f / hz);
            // Through: ahead of the target while their cross-sections still overlap (a glancing
            // hit may deflect the bullet past the target's side).
            const Vec3 b = w.info(bullet)->pose.p, t = w.info(target)->pose.p;
            const bool beside = std::fabs(b.y - t.y) >= 0.1f || std::fabs(b.z - t.z) >= 0.1f;
            ASSERT_TRUE(b.x < t.x || beside) << speed << " m/s, " << hz << " Hz, phase " << phase
                                             << ", offset " << offset << ": passed through";
          }
          EXPECT_GT(w.info(target)->linear_velocity.x, 0.2f * speed) << "the target was not hit";
        }
      }
    }
  }
}

}  // namespace
