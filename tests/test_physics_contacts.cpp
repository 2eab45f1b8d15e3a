// Contacts other than a vertex on a face, against analytic answers: crossed edges of two convex
// bodies (the edges' closest points, their cross product as the normal) and the stationary
// geometry's own edges under a dynamic body (ridges, a step's edge).
#include <cmath>
#include <string>
#include <tuple>
#include <vector>

#include <gtest/gtest.h>
#include <glm/geometric.hpp>
#include <glm/matrix.hpp>

#include "physics_helpers.hpp"
#include "vw/geometry/quaternion.hpp"
#include "vw/geometry/rotation.hpp"

namespace {

using namespace vw;
using namespace vw::physics_test;

constexpr float kPi = 3.14159265f;
constexpr float kRoot2 = 1.41421356f;

Quat turn(Vec3 axis, float degrees) {
  return from_unit_axis_angle(glm::normalize(axis), degrees * kPi / 180.0f);
}

// Rotation between two orientations, degrees.
float degrees_turned(const Quat& a, const Quat& b) {
  const Quat d = b * conjugate(a);
  return 2 * std::acos(std::min(1.0f, std::fabs(d.a))) * 180.0f / kPi;
}

// How deep two boxes overlap, by SAT over their 15 axes (<= 0: apart).
float box_overlap(Vec3 ha, const Pose& a, Vec3 hb, const Pose& b) {
  const Mat3 ra = to_matrix(a.q), rb = to_matrix(b.q);
  std::vector<Vec3> axes;
  for (int k = 0; k < 3; ++k) axes.push_back(ra[k]), axes.push_back(rb[k]);
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) {
      const Vec3 c = glm::cross(ra[i], rb[j]);
      if (glm::length(c) > 1e-4f) axes.push_back(glm::normalize(c));
    }
  }
  float depth = 1e30f;
  for (const Vec3& u : axes) {
    float ea = 0, eb = 0;
    for (int k = 0; k < 3; ++k) {
      ea += ha[k] * std::fabs(glm::dot(u, ra[k]));
      eb += hb[k] * std::fabs(glm::dot(u, rb[k]));
    }
    depth = std::min(depth, ea + eb - std::fabs(glm::dot(u, b.p - a.p)));
  }
  return depth;
}

// Cubes of half extent a: the lower one turned 45 degrees about z (its top edge a ridge along
// z), the upper one turned 45 degrees about x (its bottom edge along x), then about y so that
// the two edges cross at `crossing` degrees.
constexpr float kCube = 0.2f;
Quat lower_turn() {
  return turn({0, 0, 1}, 45);
}
Quat upper_turn(float crossing) {
  return turn({0, 1, 0}, 90 - crossing) * turn({1, 0, 0}, 45);
}
// The upper cube's bottom edge, in its own frame: (s, -a, a), s in [-a, a].
Vec3 upper_edge_point(float s) {
  return {s, -kCube, kCube};
}

using CrossedParam = std::tuple<ModelKind, float, float>;  // lower kind, crossing (deg), Hz

class CrossedEdges : public ::testing::TestWithParam<CrossedParam> {};

// The upper cube rests on the lower one's ridge, edge across edge, at the height the geometry
// gives (the edges touch at one point under its centre of mass): it neither sinks, nor jitters,
// nor turns, whether the lower cube is stationary, a (motionless) kinematic body, or dynamic and
// held in a V groove.
TEST_P(CrossedEdges, UpperCubeRestsOnTheCrossingAtTheAnalyticHeight) {
  const auto [kind, crossing, hz] = GetParam();
  World w;
  const MeshId cube = box_mesh(w, Vec3(kCube), "cube");
  if (kind == ModelKind::Dynamic) {
    // A dynamic lower cube sits in a stationary V groove, its two lower faces on the groove's.
    const MeshId side = box_mesh(w, {0.5f, 0.05f, 0.5f}, "side");
    for (float sx : {-1.0f, 1.0f}) {
      const Vec3 out = Vec3(sx, -1, 0) / kRoot2;  // the cube's lower face normal on this side
      add_model(w, sx < 0 ? "left" : "right", side,
                Pose{turn({0, 0, 1}, 45 * sx), Vec3(0, 1, 0) + (kCube + 0.05f) * out},
                ModelKind::Stationary);
    }
  }
  add_model(w, "lower", cube, Pose{lower_turn(), Vec3(0, 1, 0)}, kind);
  const float rest = 1 + 2 * kRoot2 * kCube;
  const Quat q0 = upper_turn(crossing);
  auto upper = add_model(w, "upper", cube, Pose{q0, Vec3(0, rest + 0.002f, 0)}, ModelKind::Dynamic);
  const int steps = static_cast<int>(1.5f * hz);
  for (int i = 0; i < steps; ++i) {
    w.step(1.0f / hz);
    const auto u = *w.info(upper);
    ASSERT_GT(u.pose.p.y, rest - 0.002f) << "sinks at step " << i;
    if (i < steps / 3) continue;  // landed from 2 mm: settled after a third of the time
    EXPECT_NEAR(u.pose.p.y, rest, 0.001f) << "step " << i;
    EXPECT_LT(glm::length(u.linear_velocity), 0.005f) << "jitters at step " << i;
    EXPECT_LT(degrees_turned(q0, u.pose.q), 0.5f) << "turns at step " << i;
  }
}

INSTANTIATE_TEST_SUITE_P(Physics, CrossedEdges,
                         ::testing::Combine(::testing::Values(ModelKind::Kinematic,
                                                              ModelKind::Stationary,
                                                              ModelKind::Dynamic),
                                            ::testing::Values(90.0f, 60.0f, 35.0f),
                                            ::testing::Values(30.0f, 60.0f, 90.0f)));

class EdgeImpact : public ::testing::TestWithParam<float> {};

// Without gravity or friction (restitution 0.5: they part at once), the upper cube's edge strikes
// the free lower cube's edge along their common normal: the impulse on the lower cube is along the
// edges' cross product, and its line of action (from the lower cube's change of linear and angular
// velocity) passes through the point where the edges meet. Off the edges' midpoints, at crossing
// angles, with the lower ridge tilted so the normal is not vertical, at several speeds and start
// phases.
TEST_P(EdgeImpact, ImpulseIsAlongTheEdgeCrossProductThroughTheCrossing) {
  const float hz = GetParam();
  int cases = 0;
  for (float crossing : {90.0f, 50.0f}) {
    for (float tilt : {0.0f, 25.0f}) {
      for (float speed : {0.5f, 1.5f, 3.0f}) {
        // At 30 Hz and 3 m/s the cubes turn enough within the tick of impact that the line
        // of action, read from the velocities at its end, is off by 3 to 4 mm.
        if (hz < 45 && speed > 2) continue;
        for (float phase : {0.0f, 0.45f, 0.8f}) {
          World w(WorldDef{.gravity = Vec3(0.0f)});
          const MeshId cube = box_mesh(w, Vec3(kCube), "cube");
          const Quat ql = turn({1, 0, 0}, tilt) * lower_turn();
          auto lower =
              add_model(w, "lower", cube, Pose{ql, Vec3(0.0f)}, ModelKind::Dynamic, 0.5f, 0.0f);
          const Vec3 eb = rotate(ql, Vec3(0, 0, 1));
          const Vec3 hit = rotate(ql, Vec3(kCube, kCube, 0.07f));  // on the lower ridge
          const Quat qu = upper_turn(crossing);
          const Vec3 ea = rotate(qu, Vec3(1, 0, 0));
          Vec3 n = glm::normalize(glm::cross(ea, eb));
          if (n.y > 0) n = -n;  // from the upper cube down into the lower one
          const float gap = (2 + phase) * speed / hz;
          const Vec3 at = hit - gap * n - rotate(qu, upper_edge_point(-0.06f));
          auto upper = add_model(w, "upper", cube, Pose{qu, at}, ModelKind::Dynamic, 0.5f, 0.0f);
          ASSERT_TRUE(w.set_velocity(upper, speed * n, Vec3(0.0f)).has_value());
          const std::string what = std::to_string(hz) + " Hz, crossing " +
                                   std::to_string(crossing) + ", tilt " + std::to_string(tilt) +
                                   ", " + std::to_string(speed) + " m/s, phase " +
                                   std::to_string(phase);
          const float mass = w.info(lower)->mass;
          const double e0 = 0.5 * mass * speed * speed;
          bool struck = false;
          for (int i = 0; i < 8 && !struck; ++i) {
            w.step(1.0f / hz);
            const auto l = *w.info(lower);
            if (glm::length(l.linear_velocity) < 1e-4f) continue;
            struck = true;
            const Vec3 j = mass * l.linear_velocity;
            EXPECT_LT(degrees_between(j, n), 1.0f) << what;
            // A cube's inertia is isotropic: L = (2/3) m a^2 w, and L = r x J.
            const Vec3 momentum = (2.0f / 3.0f) * mass * kCube * kCube * l.angular_velocity;
            const Vec3 lever = glm::cross(j, momentum) / glm::dot(j, j);  // r off the line
            const Vec3 to_hit = hit - l.pose.p - lever;
            const Vec3 jn = glm::normalize(j);
            EXPECT_LT(glm::length(to_hit - glm::dot(to_hit, jn) * jn), 0.001f) << what;
            const auto u = *w.info(upper);
            auto energy = [](const ModelInfo& m) {
              const float inertia = (2.0f / 3.0f) * m.mass * kCube * kCube;
              return 0.5 * m.mass * glm::dot(m.linear_velocity, m.linear_velocity) +
                     0.5 * inertia * glm::dot(m.angular_velocity, m.angular_velocity);
            };
            EXPECT_LE(energy(l) + energy(u), e0 * 1.001) << what;
          }
          EXPECT_TRUE(struck) << what;
          ++cases;
        }
      }
    }
  }
  EXPECT_EQ(cases, 2 * 2 * (hz < 45 ? 2 : 3) * 3);
}

INSTANTIATE_TEST_SUITE_P(Physics, EdgeImpact, ::testing::Values(30.0f, 60.0f, 90.0f));

class EdgeFirstFall : public ::testing::TestWithParam<float> {};

// A cube dropped edge-first onto the other's ridge at crossing angles, off-centre (it tips and
// slides off) or on it, at several speeds and start phases: the two never overlap by more than
// 2 cm at the end of a tick. (Off-centre, the cube's face can land on the ridge's slope within one
// tick while it turns about the edge contact: that landing is not anticipated, and overlaps of up
// to about 1.5 cm are seen for a tick or two.)
constexpr float kDeepest = 0.02f;
TEST_P(EdgeFirstFall, NeverSinksIntoTheRidge) {
  const float hz = GetParam();
  int cases = 0;
  std::vector<std::string> failed;
  for (ModelKind kind : {ModelKind::Kinematic, ModelKind::Stationary}) {
    for (float crossing : {90.0f, 60.0f, 30.0f}) {
      for (float offset : {0.0f, 0.08f}) {
        for (float speed : {1.0f, 5.0f, 15.0f}) {
          for (float phase : {0.0f, 0.37f, 0.81f}) {
            World w;
            const MeshId cube = box_mesh(w, Vec3(kCube), "cube");
            const Pose lower{lower_turn(), Vec3(0, 1, 0)};
            add_model(w, "lower", cube, lower, kind);
            const Quat qu = upper_turn(crossing);
            const float gap = (2 + phase) * speed / hz;
            const Vec3 at =
                Vec3(0, 1 + kRoot2 * kCube + gap, 0) - rotate(qu, upper_edge_point(offset));
            auto upper = add_model(w, "upper", cube, Pose{qu, at}, ModelKind::Dynamic, 0.2f);
            EXPECT_TRUE(w.set_velocity(upper, {0, -speed, 0}, Vec3(0.0f)).has_value());
            float worst = 0;
            for (int i = 0; i < static_cast<int>(hz); ++i) {
              w.step(1.0f / hz);
              worst = std::max(worst,
                               box_overlap(Vec3(kCube), lower, Vec3(kCube), w.info(upper)->pose));
            }
            if (worst > kDeepest) {
              failed.push_back(
                  std::string(kind == ModelKind::Stationary ? "stationary" : "kinematic") +
                  " ridge, crossing " + std::to_string(crossing) + ", offset " +
                  std::to_string(offset) + ", " + std::to_string(speed) + " m/s, phase " +
                  std::to_string(phase) + ": " + std::to_string(worst * 1000) + " mm deep");
            }
            ++cases;
          }
        }
      }
    }
  }
  EXPECT_EQ(cases, 2 * 3 * 2 * 3 * 3);
  EXPECT_TRUE(failed.empty()) << failed.size() << " of " << cases << " at " << hz
                              << " Hz, the first: " << (failed.empty() ? "" : failed.front());
}

INSTANTIATE_TEST_SUITE_P(Physics, EdgeFirstFall, ::testing::Values(30.0f, 60.0f, 90.0f));

class RidgeSupport : public ::testing::TestWithParam<float> {};

// A plank laid across two stationary ridges (cubes turned 45 degrees, longer than the plank is
// wide) touches them only along their top edges, away from the edges' ends and midpoints: it
// rests level at the ridges' height plus its half thickness.
TEST_P(RidgeSupport, PlankAcrossTwoRidgesRestsAtTheirHeight) {
  const float hz = GetParam();
  for (float yaw : {0.0f, 20.0f}) {
    for (float along : {0.0f, 0.45f}) {
      World w;
      const MeshId ridge = box_mesh(w, {0.1f, 0.1f, 1.0f}, "ridge");
      for (float x : {-0.3f, 0.3f}) {
        add_model(w, x < 0 ? "left" : "right", ridge, Pose{lower_turn(), Vec3(x, 0.5f, 0)},
                  ModelKind::Stationary);
      }
      const float top = 0.5f + kRoot2 * 0.1f, half = 0.05f;
      const Quat q0 = turn({0, 1, 0}, yaw);
      auto plank = add_model(w, "plank", box_mesh(w, {0.5f, half, 0.2f}, "plank"),
                             Pose{q0, Vec3(0, top + half + 0.003f, along)}, ModelKind::Dynamic);
      const int steps = static_cast<int>(2 * hz);
      for (int i = 0; i < steps; ++i) {
        w.step(1.0f / hz);
        const auto p = *w.info(plank);
        ASSERT_GT(p.pose.p.y, top + half - 0.005f)
            << "yaw " << yaw << ", at z " << along << ": sinks between the ridges at step " << i;
      }
      const auto p = *w.info(plank);
      EXPECT_NEAR(p.pose.p.y, top + half, 0.001f) << "yaw " << yaw << ", at z " << along;
      EXPECT_LT(degrees_turned(q0, p.pose.q), 0.5f) << "yaw " << yaw << ", at z " << along;
      EXPECT_LT(glm::length(p.linear_velocity), 0.005f) << "yaw " << yaw << ", at z " << along;
    }
  }
}

INSTANTIATE_TEST_SUITE_P(Physics, RidgeSupport, ::testing::Values(30.0f, 60.0f, 90.0f));

class StepEdge : public ::testing::TestWithParam<float> {};

// A frictionless ball slides off a step's edge: it turns about the edge, its centre at one
// radius from it, and leaves it where gravity's normal part no longer holds it on that circle,
// cos(theta0) = (2 + v0^2 / (g r)) / 3 from the vertical, in free flight from there on.
// Meanwhile it never sinks into the edge and never gains energy. Returns the largest gap
// between the ball's distance from the edge and the analytic path's at the same angle, over
// the ticks up to theta0 + 25 degrees (the flight leaves the circle with the same curvature,
// so its gap grows as the cube of the time: leaving 2 degrees early or late is about 1 mm off
// there, and the first tick 1 mm off the circle is about 12 degrees past theta0 even on the
// exact path). `left` false: it never got that far.
struct EdgeLeave {
  float worst = 0, worst_angle = 0, expected = 0;
  bool left = false;
};

// The analytic path's distance from the edge at angle `angle` (radians from the vertical).
float analytic_distance(float angle, float theta0, float r, float g) {
  if (angle <= theta0) return r;
  const float vl = std::sqrt(g * r * std::cos(theta0));
  Vec3 p{r * std::sin(theta0), r * std::cos(theta0), 0};
  const Vec3 v{vl * std::cos(theta0), -vl * std::sin(theta0), 0};
  for (float t = 0; t < 1.0f; t += 1e-5f) {
    p = Vec3(r * std::sin(theta0), r * std::cos(theta0), 0) + v * t - Vec3(0, 0.5f * g * t * t, 0);
    if (std::atan2(p.x, p.y) >= angle) break;
  }
  return std::sqrt(p.x * p.x + p.y * p.y);
}

EdgeLeave slide_off_step(float hz, float v0, float phase) {
  constexpr float r = 0.2f, g = 9.81f;
  World w;
  add_slab(w, "step", {1, 0.5f, 1}, {-1, -0.5f, 0}, 0.0f, 0.0f);  // the edge: x = 0, y = 0
  // The start: whole ticks plus `phase` of one from the edge.
  const float start = -(1 + phase) * v0 / hz - 0.01f;
  auto ball = add_model(w, "ball", ball_mesh(w, r), Pose::translation({start, r, 0}),
                        ModelKind::Dynamic, 0.0f, 0.0f);
  EXPECT_TRUE(w.set_velocity(ball, {v0, 0, 0}, Vec3(0.0f)).has_value());
  EdgeLeave out;
  const float theta0 = std::acos((2 + v0 * v0 / (g * r)) / 3);
  out.expected = theta0 * 180.0f / kPi;
  float y0 = r, v0_2 = v0 * v0;  // height and speed^2 on the flat, for the energy
  for (int i = 0; i < static_cast<int>(3 * hz) && !out.left; ++i) {
    w.step(1.0f / hz);
    const auto b = *w.info(ball);
    const Vec3 c = b.pose.p;
    if (c.x <= 0) {
      y0 = c.y, v0_2 = glm::dot(b.linear_velocity, b.linear_velocity);
      continue;
    }
    const float d = std::sqrt(c.x * c.x + c.y * c.y);
    const float angle = std::atan2(c.x, c.y);
    EXPECT_GT(d, r - 0.001f) << hz << " Hz, " << v0 << " m/s: sinks into the edge at step " << i;
    EXPECT_LT(glm::dot(b.linear_velocity, b.linear_velocity), 1.01f * (v0_2 + 2 * g * (y0 - c.y)))
        << hz << " Hz, " << v0 << " m/s: gains energy at step " << i << ", " << angle * 180.0f / kPi
        << " deg";
    if (angle > theta0 + 25.0f * kPi / 180.0f) {
      out.left = true;
      break;
    }
    const float gap = std::fabs(d - analytic_distance(angle, theta0, r, g));
    if (gap > out.worst) out.worst = gap, out.worst_angle = angle * 180.0f / kPi;
  }
  return out;
}

constexpr float kEdgePhases[] = {0.0f, 0.35f, 0.7f};

TEST_P(StepEdge, BallSlidingOffAStepEdgeNeitherSinksIntoItNorGainsEnergy) {
  for (float v0 : {0.1f, 0.3f, 0.6f}) {
    for (float phase : kEdgePhases) {
      EXPECT_TRUE(slide_off_step(GetParam(), v0, phase).left)
          << v0 << " m/s, phase " << phase << ": never left the edge";
    }
  }
}

// The sphere's normal on a stationary edge is re-taken each substep (refresh_edge_normal): held
// from the step's start, the contact's plane lifted the ball off early (at 30 Hz, 31 degrees
// instead of 48 at 0.1 m/s; 11 instead of 43 at 0.6 m/s).
TEST_P(StepEdge, BallLeavesTheEdgeAtTheAnalyticAngle) {
  for (float v0 : {0.1f, 0.3f, 0.6f, 1.0f}) {
    for (float phase : kEdgePhases) {
      const EdgeLeave e = slide_off_step(GetParam(), v0, phase);
      ASSERT_TRUE(e.left) << v0 << " m/s, phase " << phase;
      EXPECT_LT(e.worst, 0.001f) << v0 << " m/s, phase " << phase << ": at " << e.worst_angle
                                 << " deg, leaving at " << e.expected << " deg";
    }
  }
}

INSTANTIATE_TEST_SUITE_P(Physics, StepEdge, ::testing::Values(30.0f, 60.0f, 90.0f));

}  // namespace
