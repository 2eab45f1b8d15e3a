// Section 3.2: rotation matrices, the three rules, yaw/pitch/roll and the kinematic singularity.
#include <random>

#include <gtest/gtest.h>
#include <glm/matrix.hpp>

#include "test_helpers.hpp"
#include "vw/geometry/quaternion.hpp"
#include "vw/geometry/rotation.hpp"

using vw::Mat2;
using vw::Mat3;
using vw::Vec3;
using vwtest::near_matrix;
using vwtest::near_vec;

namespace {
const float kHalfPi = 0.5f * vw::kPi;
Mat2 mat2_rows(float a, float b, float c, float d) {
  return Mat2(a, c, b, d);
}
}  // namespace

TEST(Rotation2D, QuarterTurnTakesXToY) {
  const vw::Vec2 p = vw::rotation_2d(kHalfPi) * vw::Vec2(1, 0);
  EXPECT_NEAR(p.x, 0, 1e-6);
  EXPECT_NEAR(p.y, 1, 1e-6);
  EXPECT_TRUE(vw::check_rotation(vw::rotation_2d(0.3f)).valid());
}

// Figure 3.5: which of the eight matrices are rotations, and which rule the others break.
TEST(Rotation2D, Figure35RulesReportWhatFails) {
  EXPECT_TRUE(vw::check_rotation(mat2_rows(1, 0, 0, 1)).valid());
  EXPECT_TRUE(vw::check_rotation(mat2_rows(-1, 0, 0, -1)).valid());  // 180 degrees

  const auto mirror = vw::check_rotation(mat2_rows(-1, 0, 0, 1));
  EXPECT_TRUE(mirror.unit_columns);
  EXPECT_TRUE(mirror.orthogonal_columns);
  EXPECT_FALSE(mirror.no_mirror);
  EXPECT_NEAR(mirror.determinant, -1, 1e-6);
  EXPECT_NE(mirror.describe().find("mirror"), std::string::npos);

  const auto scale = vw::check_rotation(mat2_rows(2, 0, 0, 2));
  EXPECT_FALSE(scale.unit_columns);
  EXPECT_TRUE(scale.orthogonal_columns);
  EXPECT_NE(scale.describe().find("stretching"), std::string::npos);

  const auto stretch_y = vw::check_rotation(mat2_rows(1, 0, 0, 2));
  EXPECT_FALSE(stretch_y.unit_columns);

  const auto shear = vw::check_rotation(mat2_rows(1, 1, 0, 1));
  EXPECT_FALSE(shear.orthogonal_columns);
  EXPECT_NE(shear.describe().find("shearing"), std::string::npos);

  const auto singular = vw::check_rotation(mat2_rows(1, 1, 1, 1));
  EXPECT_FALSE(singular.valid());
  EXPECT_NEAR(singular.determinant, 0, 1e-6);
}

TEST(Rotation3D, AxisMatricesMatchTheBook) {
  // (3.16)-(3.18) at 90 degrees, counter-clockwise about each axis.
  EXPECT_TRUE(near_vec(vw::roll_z(kHalfPi) * Vec3(1, 0, 0), {0, 1, 0}, 1e-6f));
  EXPECT_TRUE(near_vec(vw::pitch_x(kHalfPi) * Vec3(0, 1, 0), {0, 0, 1}, 1e-6f));
  EXPECT_TRUE(near_vec(vw::yaw_y(kHalfPi) * Vec3(0, 0, 1), {1, 0, 0}, 1e-6f));
  // The slip the guide warns about: a yaw by pi/2 takes (1,0,0) to (0,0,-1).
  EXPECT_TRUE(near_vec(vw::yaw_y(kHalfPi) * Vec3(1, 0, 0), {0, 0, -1}, 1e-6f));
  EXPECT_FLOAT_EQ(vw::at(vw::yaw_y(0.4f), 0, 2), std::sin(0.4f));
  EXPECT_FLOAT_EQ(vw::at(vw::yaw_y(0.4f), 2, 0), -std::sin(0.4f));
}

TEST(Rotation3D, YawThenPitchDoesNotCommute) {
  // "a yaw by pi/2 followed by a pitch by pi/2" is R_x R_y; the other order is R_y R_x.
  const Mat3 yaw_then_pitch = vw::pitch_x(kHalfPi) * vw::yaw_y(kHalfPi);
  const Mat3 pitch_then_yaw = vw::yaw_y(kHalfPi) * vw::pitch_x(kHalfPi);
  EXPECT_TRUE(near_vec(yaw_then_pitch * Vec3(1, 0, 0), {0, 1, 0}, 1e-6f));
  EXPECT_TRUE(near_vec(pitch_then_yaw * Vec3(1, 0, 0), {0, 0, -1}, 1e-6f));
  EXPECT_FALSE(near_matrix(yaw_then_pitch, pitch_then_yaw, 0.5f));
}

TEST(Rotation3D, YprComposesYawPitchRollInThatOrder) {
  const Mat3 r = vw::rotation_ypr(0.3f, -0.7f, 1.1f);
  EXPECT_TRUE(near_matrix(r, vw::yaw_y(0.3f) * vw::pitch_x(-0.7f) * vw::roll_z(1.1f), 1e-6f));
  EXPECT_TRUE(vw::check_rotation(r).valid());
}

TEST(Rotation3D, GimbalLockProduct327) {
  std::mt19937 rng(3);
  std::uniform_real_distribution<float> u(-vw::kPi, vw::kPi);
  for (int i = 0; i < 200; ++i) {
    const float alpha = u(rng), gamma = u(rng);
    const Mat3 r = vw::yaw_y(alpha) * vw::pitch_x(kHalfPi) * vw::roll_z(gamma);
    const float c = std::cos(alpha - gamma), s = std::sin(alpha - gamma);
    EXPECT_TRUE(near_matrix(r, vw::mat3_rows(c, s, 0, 0, 0, -1, -s, c, 0), 1e-5f));
    const vw::YprResult back = vw::to_ypr(r);
    EXPECT_TRUE(back.gimbal_lock);
    EXPECT_NEAR(back.angles.pitch, kHalfPi, 1e-3);
    EXPECT_EQ(back.angles.roll, 0.0f);
    EXPECT_TRUE(near_matrix(vw::rotation_ypr(back.angles), r, 2e-3f));
  }
}

TEST(Rotation3D, GimbalLockAtNegativePitchAndTolerance) {
  const Mat3 r = vw::rotation_ypr(0.5f, -kHalfPi, 0.2f);
  const auto back = vw::to_ypr(r);
  EXPECT_TRUE(back.gimbal_lock);
  EXPECT_TRUE(near_matrix(vw::rotation_ypr(back.angles), r, 2e-3f));
  // Just outside the tolerance the angles are recovered individually.
  const auto near_lock = vw::to_ypr(vw::rotation_ypr(0.5f, kHalfPi - 0.01f, 0.2f));
  EXPECT_FALSE(near_lock.gimbal_lock);
  EXPECT_NEAR(near_lock.angles.yaw, 0.5f, 2e-3);
  EXPECT_NEAR(near_lock.angles.roll, 0.2f, 2e-3);
  EXPECT_TRUE(vw::to_ypr(vw::rotation_ypr(0.5f, kHalfPi - 0.01f, 0.2f), 0.02f).gimbal_lock);
}

TEST(Rotation3D, YprRoundTripOverRandomAngles) {
  std::mt19937 rng(11);
  std::uniform_real_distribution<float> yaw(-vw::kPi + 0.01f, vw::kPi - 0.01f);
  std::uniform_real_distribution<float> pitch(-kHalfPi + 0.01f, kHalfPi - 0.01f);
  for (int i = 0; i < 5000; ++i) {
    const vw::YawPitchRoll a{yaw(rng), pitch(rng), yaw(rng)};
    const auto back = vw::to_ypr(vw::rotation_ypr(a));
    ASSERT_FALSE(back.gimbal_lock);
    EXPECT_NEAR(back.angles.yaw, a.yaw, 2e-3) << i;
    EXPECT_NEAR(back.angles.pitch, a.pitch, 1e-4) << i;
    EXPECT_NEAR(back.angles.roll, a.roll, 2e-3) << i;
  }
}

TEST(Rotation3D, YprRangesOverRandomRotations) {
  std::mt19937 rng(12);
  for (int i = 0; i < 5000; ++i) {
    const Mat3 r = vw::to_matrix(vwtest::random_quat(rng));
    const auto back = vw::to_ypr(r);
    EXPECT_GT(back.angles.yaw, -vw::kPi);
    EXPECT_LE(back.angles.yaw, vw::kPi);
    EXPECT_GE(back.angles.pitch, -kHalfPi);
    EXPECT_LE(back.angles.pitch, kHalfPi);
    EXPECT_TRUE(near_matrix(vw::rotation_ypr(back.angles), r, back.gimbal_lock ? 3e-3f : 1e-4f));
  }
}

TEST(Rotation3D, RandomRotationsSatisfyTheRules) {
  std::mt19937 rng(13);
  for (int i = 0; i < 5000; ++i) {
    const Mat3 r = vw::to_matrix(vwtest::random_quat(rng));
    EXPECT_TRUE(near_matrix(glm::transpose(r) * r, Mat3(1.0f), 1e-5f));
    EXPECT_NEAR(glm::determinant(r), 1.0f, 1e-5);
    EXPECT_TRUE(vw::check_rotation(r).valid()) << vw::check_rotation(r).describe();
  }
}

TEST(Rotation3D, ThreeDimensionalRuleViolations) {
  const auto mirror = vw::check_rotation(vw::mat3_rows(1, 0, 0, 0, 1, 0, 0, 0, -1));
  EXPECT_TRUE(mirror.unit_columns && mirror.orthogonal_columns);
  EXPECT_FALSE(mirror.no_mirror);
  const auto shear = vw::check_rotation(vw::mat3_rows(1, 0.2f, 0, 0, 1, 0, 0, 0, 1));
  EXPECT_FALSE(shear.orthogonal_columns);
  EXPECT_FALSE(shear.unit_columns);
  EXPECT_EQ(vw::check_rotation(Mat3(1.0f)).describe(), "");
}

TEST(Rotation3D, OrthonormalizeRepairsDrift) {
  std::mt19937 rng(17);
  std::uniform_real_distribution<float> noise(-0.02f, 0.02f);
  for (int i = 0; i < 500; ++i) {
    const Mat3 r = vw::to_matrix(vwtest::random_quat(rng));
    Mat3 drifted = r;
    for (int c = 0; c < 3; ++c)
      for (int k = 0; k < 3; ++k) drifted[c][k] += noise(rng);
    ASSERT_FALSE(vw::check_rotation(drifted, 1e-4f).valid());
    auto fixed = vw::orthonormalize(drifted);
    ASSERT_TRUE(fixed.has_value());
    EXPECT_TRUE(vw::check_rotation(*fixed, 1e-5f).valid());
    EXPECT_TRUE(near_matrix(*fixed, r, 0.05f));
  }
  // Many small products drift; one call brings the result back.
  Mat3 acc(1.0f);
  const Mat3 step = vw::to_matrix(*vw::from_axis_angle({1, 2, 3}, 0.001f));
  for (int i = 0; i < 100000; ++i) acc = acc * step;
  EXPECT_TRUE(vw::check_rotation(*vw::orthonormalize(acc), 1e-6f).valid());
  EXPECT_FALSE(vw::orthonormalize(vw::mat3_rows(1, 0, 0, 0, 1, 0, 0, 0, -1)).has_value());
  EXPECT_FALSE(vw::orthonormalize(Mat3(0.0f)).has_value());
}
