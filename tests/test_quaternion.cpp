// Section 3.3: axis-angle and unit quaternions, (3.30)-(3.34), double cover and interpolation.
#include <random>

#include <gtest/gtest.h>
#include <glm/gtc/quaternion.hpp>

#include "test_helpers.hpp"
#include "vw/geometry/glm_interop.hpp"
#include "vw/geometry/quaternion.hpp"
#include "vw/geometry/rotation.hpp"

using vw::Mat3;
using vw::Quat;
using vw::Vec3;
using vwtest::near_matrix;
using vwtest::near_vec;

namespace {
const float kS = 1.0f / std::sqrt(2.0f);
const float kHalfPi = 0.5f * vw::kPi;
}  // namespace

// Figure 3.11, row by row: quaternion <-> axis-angle, and the matrix it stands for.
TEST(Quaternion, Figure311Table) {
  struct Row {
    Quat q;
    Vec3 axis;
    float angle;
    Mat3 matrix;
  };
  const Row rows[] = {
      {{0, 1, 0, 0}, {1, 0, 0}, vw::kPi, vw::pitch_x(vw::kPi)},
      {{0, 0, 1, 0}, {0, 1, 0}, vw::kPi, vw::yaw_y(vw::kPi)},
      {{0, 0, 0, 1}, {0, 0, 1}, vw::kPi, vw::roll_z(vw::kPi)},
      {{kS, kS, 0, 0}, {1, 0, 0}, kHalfPi, vw::pitch_x(kHalfPi)},
      {{kS, 0, kS, 0}, {0, 1, 0}, kHalfPi, vw::yaw_y(kHalfPi)},
      {{kS, 0, 0, kS}, {0, 0, 1}, kHalfPi, vw::roll_z(kHalfPi)},
  };
  for (const Row& row : rows) {
    const Quat q = *vw::from_axis_angle(row.axis, row.angle);
    EXPECT_NEAR(q.a, row.q.a, 1e-6);
    EXPECT_NEAR(q.b, row.q.b, 1e-6);
    EXPECT_NEAR(q.c, row.q.c, 1e-6);
    EXPECT_NEAR(q.d, row.q.d, 1e-6);
    const vw::AxisAngle aa = vw::to_axis_angle(row.q);
    EXPECT_TRUE(aa.axis_defined);
    EXPECT_TRUE(near_vec(aa.axis, row.axis, 1e-6f));
    EXPECT_NEAR(aa.angle, row.angle, 1e-6);
    EXPECT_TRUE(near_matrix(vw::to_matrix(row.q), row.matrix, 1e-6f));
  }
  // The identity row: (3.31) breaks at a = 1; the axis is undefined and the angle 0.
  const vw::AxisAngle id = vw::to_axis_angle(Quat::identity());
  EXPECT_FALSE(id.axis_defined);
  EXPECT_EQ(id.angle, 0.0f);
  EXPECT_EQ(*vw::from_axis_angle({0, 0, 0}, 0.0f), Quat::identity());
  EXPECT_FALSE(vw::from_axis_angle({0, 0, 0}, 1.0f).has_value());
  EXPECT_FALSE(vw::from_axis_angle({0, NAN, 0}, 1.0f).has_value());
}

// The example after (3.34), corrected: the yaw by pi/2 takes (1,0,0) to (0,0,-1).
TEST(Quaternion, BookExampleYawOfXAxis) {
  const Quat q{kS, 0, kS, 0};
  EXPECT_TRUE(near_vec(vw::rotate_sandwich(q, {1, 0, 0}), {0, 0, -1}, 1e-6f));
  EXPECT_TRUE(near_vec(vw::rotate(q, {1, 0, 0}), {0, 0, -1}, 1e-6f));
  const Quat p = q * Quat{0, 1, 0, 0} * vw::inverse(q);
  EXPECT_NEAR(p.a, 0, 1e-6);
}

TEST(Quaternion, ProductMatchesMatrixProduct) {
  std::mt19937 rng(21);
  for (int i = 0; i < 5000; ++i) {
    const Quat q1 = vwtest::random_quat(rng), q2 = vwtest::random_quat(rng);
    ASSERT_TRUE(near_matrix(vw::to_matrix(q1 * q2), vw::to_matrix(q1) * vw::to_matrix(q2), 1e-5f))
        << i;
  }
}

TEST(Quaternion, DoubleCoverAndInverse) {
  std::mt19937 rng(22);
  for (int i = 0; i < 5000; ++i) {
    const Quat q = vwtest::random_quat(rng);
    EXPECT_TRUE(near_matrix(vw::to_matrix(q), vw::to_matrix(-q), 1e-6f));
    EXPECT_TRUE(vw::same_rotation(q, -q));
    const Quat c = vw::canonical(-q);
    EXPECT_GE(c.a, 0.0f);
    EXPECT_TRUE(vw::same_rotation(c, q));
    const Quat id = q * vw::inverse(q);
    EXPECT_NEAR(id.a, 1, 1e-6);
    EXPECT_NEAR(vw::angle_between(q, -q), 0.0f, 1e-3);
    EXPECT_TRUE(
        near_matrix(vw::to_matrix(vw::inverse(q)), glm::transpose(vw::to_matrix(q)), 1e-6f));
  }
  EXPECT_GT(vw::canonical({0, -1, 0, 0}).b, 0);
}

TEST(Quaternion, RotationFormsAgree) {
  std::mt19937 rng(23);
  for (int i = 0; i < 5000; ++i) {
    const Quat q = vwtest::random_quat(rng);
    const Vec3 p = vwtest::random_vec(rng);
    const Vec3 by_matrix = vw::to_matrix(q) * p;
    EXPECT_TRUE(near_vec(vw::rotate_sandwich(q, p), by_matrix, 2e-5f)) << i;
    EXPECT_TRUE(near_vec(vw::rotate(q, p), by_matrix, 2e-5f)) << i;
  }
}

TEST(Quaternion, MatrixRoundTripForEveryTrace) {
  std::mt19937 rng(24);
  std::vector<Quat> cases;
  for (int i = 0; i < 5000; ++i) cases.push_back(vwtest::random_quat(rng));
  // Rotations by nearly pi about every axis: trace near -1, where a naive (3.32) inverse fails.
  for (int i = 0; i < 1000; ++i) {
    cases.push_back(*vw::from_axis_angle(vwtest::random_vec(rng),
                                         vw::kPi - 1e-4f * static_cast<float>(i % 10)));
  }
  cases.push_back({0, 1, 0, 0});
  cases.push_back({0, 0, 1, 0});
  cases.push_back({0, 0, 0, 1});
  cases.push_back(Quat::identity());
  for (const Quat& q : cases) {
    const Quat back = vw::from_matrix(vw::to_matrix(q));
    EXPECT_NEAR(back.norm(), 1.0f, 1e-6);
    EXPECT_GE(back.a, 0.0f);
    EXPECT_TRUE(vw::same_rotation(back, q, 1e-6f))
        << q.a << " " << q.b << " " << q.c << " " << q.d << " -> " << back.a << " " << back.b << " "
        << back.c << " " << back.d;
  }
}

TEST(Quaternion, AxisAngleRoundTrip) {
  std::mt19937 rng(25);
  std::uniform_real_distribution<float> angle(1e-3f, vw::kPi - 1e-3f);
  for (int i = 0; i < 5000; ++i) {
    const Vec3 axis = glm::normalize(vwtest::random_vec(rng));
    const float theta = angle(rng);
    const vw::AxisAngle back = vw::to_axis_angle(vw::from_unit_axis_angle(axis, theta));
    EXPECT_NEAR(back.angle, theta, 1e-5);
    EXPECT_TRUE(near_vec(back.axis, axis, 2e-3f));
  }
  // A tiny angle stays accurate (atan2 rather than acos).
  const vw::AxisAngle tiny = vw::to_axis_angle(vw::from_unit_axis_angle({0, 1, 0}, 1e-5f));
  EXPECT_NEAR(tiny.angle, 1e-5f, 1e-9);
}

TEST(Quaternion, NormalizeRejectsZero) {
  EXPECT_FALSE(vw::normalize({0, 0, 0, 0}).has_value());
  EXPECT_FALSE(vw::normalize({NAN, 0, 0, 0}).has_value());
  const Quat q = *vw::normalize({2, 0, 0, 0});
  EXPECT_EQ(q, Quat::identity());
  EXPECT_NEAR(vw::normalize({1, 2, 3, 4})->norm(), 1.0f, 1e-6);
}

TEST(Quaternion, SlerpIsUniformOnTheShorterArc) {
  std::mt19937 rng(26);
  for (int i = 0; i < 2000; ++i) {
    const Quat q0 = vwtest::random_quat(rng), q1 = vwtest::random_quat(rng);
    const float total = vw::angle_between(q0, q1);
    EXPECT_TRUE(vw::same_rotation(vw::slerp(q0, q1, 0), q0, 1e-6f));
    EXPECT_TRUE(vw::same_rotation(vw::slerp(q0, q1, 1), q1, 1e-6f));
    for (float t : {0.25f, 0.5f, 0.75f}) {
      const Quat s = vw::slerp(q0, q1, t);
      EXPECT_NEAR(s.norm(), 1.0f, 1e-5);
      EXPECT_NEAR(vw::angle_between(q0, s), t * total, 2e-3) << i << " t=" << t;
      // Flipping either end's sign changes nothing: the path is always the shorter one.
      EXPECT_TRUE(vw::same_rotation(vw::slerp(q0, -q1, t), s, 1e-5f));
      const Quat n = vw::nlerp(q0, -q1, t);
      EXPECT_LE(vw::angle_between(q0, n), total + 1e-3f);
      EXPECT_TRUE(vw::same_rotation(vw::nlerp(q0, q1, t), n, 1e-5f));
    }
    EXPECT_LE(total, vw::kPi + 1e-4f);
  }
  const Quat a = *vw::from_axis_angle({0, 1, 0}, 0.1f), b = *vw::from_axis_angle({0, 1, 0}, 0.2f);
  EXPECT_TRUE(vw::same_rotation(vw::slerp(a, b, 0.5f), *vw::from_axis_angle({0, 1, 0}, 0.15f)));
}

// The one conversion to GLM: constructor order w,x,y,z, storage x,y,z,w.
TEST(Quaternion, GlmInteropIsTheOnePlaceOfConversion) {
  const Quat q{0.5f, 0.5f, -0.5f, 0.5f};
  const glm::quat g = vw::to_glm(q);
  EXPECT_EQ(g.w, 0.5f);
  EXPECT_EQ(g.y, -0.5f);
  EXPECT_EQ(g[1], -0.5f);  // storage index 1 is y: GLM keeps x,y,z,w in memory
  EXPECT_EQ(g[3], 0.5f);
  EXPECT_EQ(vw::from_glm(g), q);
  std::mt19937 rng(27);
  for (int i = 0; i < 1000; ++i) {
    const Quat r = vwtest::random_quat(rng);
    const Vec3 p = vwtest::random_vec(rng);
    EXPECT_TRUE(near_vec(vw::to_glm(r) * p, vw::rotate(r, p), 2e-5f));
    EXPECT_TRUE(near_matrix(glm::mat3_cast(vw::to_glm(r)), vw::to_matrix(r), 1e-6f));
    const Quat s = vwtest::random_quat(rng);
    const Quat prod = vw::from_glm(vw::to_glm(r) * vw::to_glm(s));
    EXPECT_TRUE(vw::same_rotation(prod, r * s, 1e-6f));
  }
}
