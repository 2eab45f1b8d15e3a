// Translations (3.3), rigid-body transforms (3.21), their inverse (3.26), and poses.
#include <random>

#include <gtest/gtest.h>
#include <glm/matrix.hpp>

#include "test_helpers.hpp"
#include "vw/geometry/pose.hpp"
#include "vw/geometry/rotation.hpp"
#include "vw/geometry/transform.hpp"

using vw::Mat4;
using vw::Pose;
using vw::Vec3;
using vwtest::near_matrix;
using vwtest::near_vec;

// Figure 3.4: the same numbers, two meanings. Moving the triangle by (-8, -7) gives the same
// coordinates as moving the frame's origin by (+8, +7).
TEST(Transform, TwoInterpretationsOfATranslation) {
  const Vec3 vertex{9, 8, 0};
  const Pose move_model = Pose::translation({-8, -7, 0});
  const Pose frame{vw::Quat::identity(), {8, 7, 0}};  // the new origin, in old coordinates
  EXPECT_TRUE(near_vec(move_model.apply(vertex), {1, 1, 0}, 0));
  EXPECT_TRUE(near_vec(frame.to_local(vertex), {1, 1, 0}, 0));
  EXPECT_TRUE(near_vec(frame.inverse().apply(vertex), {1, 1, 0}, 0));
  EXPECT_TRUE(
      near_vec(vw::transform_point(vw::translation_matrix({-8, -7, 0}), vertex), {1, 1, 0}, 0));
}

// Figure 3.8: rotation then translation differs from translation then rotation.
TEST(Transform, RotateThenTranslateIsNotTranslateThenRotate) {
  const vw::Mat3 r = vw::roll_z(vw::kPi / 4);
  const Mat4 rb = vw::rigid_matrix(r, {2, 0, 0});
  const Mat4 other = vw::rigid_matrix(r, {0, 0, 0}) * vw::translation_matrix({2, 0, 0});
  const Vec3 corner{1, 1, 0};
  EXPECT_TRUE(near_vec(vw::transform_point(rb, corner), {2, std::sqrt(2.0f), 0}, 1e-6f));
  EXPECT_FALSE(near_vec(vw::transform_point(other, corner), vw::transform_point(rb, corner), 0.5f));
}

TEST(Transform, InverseReversesTheOrder) {
  std::mt19937 rng(31);
  for (int i = 0; i < 5000; ++i) {
    const Pose pose = vwtest::random_pose(rng);
    const Mat4 m = pose.matrix();
    EXPECT_TRUE(near_matrix(m * vw::rigid_inverse(m), Mat4(1.0f), 2e-5f));
    EXPECT_TRUE(near_matrix(vw::rigid_inverse(m), glm::inverse(m), 2e-5f));
    EXPECT_TRUE(near_matrix(pose.inverse().matrix(), vw::rigid_inverse(m), 2e-5f));
    // (3.26) written out: [R^T | 0] [I | -t].
    const Mat4 written = vw::rigid_matrix(glm::transpose(vw::to_matrix(pose.q)), {}) *
                         vw::translation_matrix(-pose.p);
    EXPECT_TRUE(near_matrix(written, vw::rigid_inverse(m), 2e-5f));
  }
  // The tempting (3.23) [R^T | -t] does not undo T_rb unless R = I.
  const Pose pose{*vw::from_axis_angle({0, 0, 1}, 1.0f), {1, 2, 3}};
  const Mat4 wrong = vw::rigid_matrix(glm::transpose(vw::to_matrix(pose.q)), -pose.p);
  EXPECT_FALSE(near_matrix(wrong * pose.matrix(), Mat4(1.0f), 0.1f));
}

TEST(Pose, ApplyMatchesTheHomogeneousMatrix) {
  std::mt19937 rng(32);
  for (int i = 0; i < 5000; ++i) {
    const Pose pose = vwtest::random_pose(rng);
    const Vec3 x = vwtest::random_vec(rng);
    EXPECT_TRUE(near_vec(pose.apply(x), vw::transform_point(pose.matrix(), x), 5e-5f));
    EXPECT_TRUE(near_vec(pose.to_local(pose.apply(x)), x, 5e-5f));
    EXPECT_TRUE(near_vec(pose.inverse().apply(pose.apply(x)), x, 5e-5f));
  }
}

TEST(Pose, CompositionIsMatrixProduct) {
  std::mt19937 rng(33);
  for (int i = 0; i < 5000; ++i) {
    const Pose a = vwtest::random_pose(rng), b = vwtest::random_pose(rng);
    const Pose ab = a * b;
    EXPECT_TRUE(near_matrix(ab.matrix(), a.matrix() * b.matrix(), 1e-4f));
    const Vec3 x = vwtest::random_vec(rng);
    EXPECT_TRUE(near_vec(ab.apply(x), a.apply(b.apply(x)), 1e-4f));
    const Pose id = ab * ab.inverse();
    EXPECT_TRUE(near_vec(id.p, {0, 0, 0}, 1e-4f));
    EXPECT_TRUE(vw::same_rotation(id.q, vw::Quat::identity(), 1e-6f));
  }
}

TEST(Pose, FromMatrixChecksRigidity) {
  std::mt19937 rng(34);
  for (int i = 0; i < 1000; ++i) {
    const Pose pose = vwtest::random_pose(rng);
    auto back = vw::pose_from_matrix(pose.matrix());
    ASSERT_TRUE(back.has_value());
    EXPECT_TRUE(vw::same_rotation(back->q, pose.q, 1e-6f));
    EXPECT_TRUE(near_vec(back->p, pose.p, 0));
  }
  Mat4 scaled = vw::rigid_matrix(vw::Mat3(2.0f), {1, 2, 3});
  auto err = vw::pose_from_matrix(scaled);
  ASSERT_FALSE(err.has_value());
  EXPECT_NE(err.error().message.find("stretching"), std::string::npos);
  Mat4 projective(1.0f);
  projective[2][3] = 1.0f;
  EXPECT_FALSE(vw::pose_from_matrix(projective).has_value());
}

TEST(Pose, InterpolateEndsAndMiddle) {
  const Pose a{vw::Quat::identity(), {0, 0, 0}};
  const Pose b{*vw::from_axis_angle({0, 1, 0}, 1.0f), {2, 4, 6}};
  const Pose mid = vw::interpolate(a, b, 0.5f);
  EXPECT_TRUE(near_vec(mid.p, {1, 2, 3}, 1e-6f));
  EXPECT_NEAR(vw::angle_between(a.q, mid.q), 0.5f, 1e-5);
}
