// Sections 3.4 and 3.5: T_eye, projections, T_p, T_st, T_can, T_vp, stereo, and the chains.
#include <random>

#include <gtest/gtest.h>
#include <glm/ext/matrix_clip_space.hpp>
#include <glm/ext/matrix_transform.hpp>

#include "test_helpers.hpp"
#include "vw/geometry/rotation.hpp"
#include "vw/geometry/transform.hpp"
#include "vw/geometry/viewing.hpp"

using vw::Convention;
using vw::Mat4;
using vw::Pose;
using vw::Vec3;
using vwtest::near_matrix;
using vwtest::near_vec;

TEST(EyeTransform, IsTheInverseOfTheEyePose) {
  EXPECT_TRUE(near_matrix(vw::eye_transform(Pose{}), Mat4(1.0f), 0));
  // An eye at (0, 0, 5) looking down -z sees the origin 5 m in front of it.
  const Mat4 t = vw::eye_transform(Pose::translation({0, 0, 5}));
  EXPECT_TRUE(near_vec(vw::transform_point(t, {0, 0, 0}), {0, 0, -5}, 1e-6f));
  std::mt19937 rng(41);
  for (int i = 0; i < 2000; ++i) {
    const Pose eye = vwtest::random_pose(rng);
    const Vec3 local = vwtest::random_vec(rng);
    // A point placed in the eye's frame comes back to the same eye coordinates (3.36).
    EXPECT_TRUE(
        near_vec(vw::transform_point(vw::eye_transform(eye), eye.apply(local)), local, 1e-4f));
  }
  // A yawed head (90 degrees left) sees the world's -x axis straight ahead.
  const Pose yawed{*vw::from_axis_angle({0, 1, 0}, vw::kPi / 2), {0, 0, 0}};
  EXPECT_TRUE(
      near_vec(vw::transform_point(vw::eye_transform(yawed), {-1, 0, 0}), {0, 0, -1}, 1e-6f));
}

TEST(LookAt, BuildsTheBookFrameAndMatchesGlm) {
  std::mt19937 rng(42);
  for (int i = 0; i < 2000; ++i) {
    const Vec3 e = vwtest::random_vec(rng), p = vwtest::random_vec(rng);
    const Vec3 up = glm::normalize(Vec3(0.1f, 1, 0.2f) + 0.3f * vwtest::random_vec(rng, 1));
    auto t = vw::look_at(e, p, up);
    if (!t) continue;  // up parallel to the view: checked below
    EXPECT_TRUE(near_matrix(*t, glm::lookAtRH(e, p, up), 2e-4f)) << i;
    // The target lands on the -z axis of the eye (the centre of the view).
    const Vec3 in_eye = vw::transform_point(*t, p);
    EXPECT_NEAR(in_eye.x, 0, 1e-3);
    EXPECT_NEAR(in_eye.y, 0, 1e-3);
    EXPECT_LT(in_eye.z, 0);
    EXPECT_TRUE(vw::check_rotation(vw::Mat3(*t), 1e-5f).valid());
  }
}

TEST(LookAt, NormalisesXHatWhenUpIsNotPerpendicular) {
  // The book's x-hat = u x z-hat has length sin(angle): here 0.5. It must be normalised.
  const Vec3 up = glm::normalize(Vec3(0, 1, std::sqrt(3.0f)));  // 60 degrees off vertical
  auto pose = vw::look_at_pose({0, 0, 0}, {0, 0, -1}, up);
  ASSERT_TRUE(pose.has_value());
  const vw::Mat3 r = vw::to_matrix(pose->q);
  EXPECT_TRUE(vw::check_rotation(r, 1e-5f).valid());
  EXPECT_TRUE(near_vec(r[0], {1, 0, 0}, 1e-5f));
  EXPECT_TRUE(near_vec(r[1], {0, 1, 0}, 1e-5f));
}

TEST(LookAt, RejectsDegenerateInput) {
  auto parallel = vw::look_at({0, 0, 0}, {0, 5, 0}, {0, 1, 0});
  ASSERT_FALSE(parallel.has_value());
  EXPECT_NE(parallel.error().message.find("parallel"), std::string::npos);
  EXPECT_FALSE(vw::look_at({0, 0, 0}, {0, -5, 0}, {0, 1, 0}).has_value());
  EXPECT_FALSE(vw::look_at({1, 1, 1}, {1, 1, 1}, {0, 1, 0}).has_value());
  EXPECT_FALSE(vw::look_at({0, 0, 0}, {0, 0, -1}, {0, 0, 0}).has_value());
}

TEST(Projection, PerspectiveAndOrthographic340) {
  // (3.40) with d = -1: the screen z = -1 in front of the eye.
  const vw::Vec2 s = vw::perspective_project({2, 1, -4}, -1);
  EXPECT_FLOAT_EQ(s.x, 0.5f);
  EXPECT_FLOAT_EQ(s.y, 0.25f);
  EXPECT_TRUE(near_vec(vw::orthographic_project({2, 1, -4}), {2, 1, 0}, 0));
  // Farther points appear smaller.
  EXPECT_LT(vw::perspective_project({2, 1, -8}, -1).x, s.x);
}

TEST(Projection, TpKeepsDepthAtNearAndFarAndItsOrder) {
  const float n = -0.5f, f = -20.0f;
  const Mat4 tp = vw::perspective_tp(n, f);
  EXPECT_NEAR(vw::transform_projective(tp, {0.1f, 0.2f, n}).z, n, 1e-5);
  EXPECT_NEAR(vw::transform_projective(tp, {0.1f, 0.2f, f}).z, f, 1e-4);
  // x and y land where (3.40) puts them with d = n.
  const Vec3 q = vw::transform_projective(tp, {1, 2, -4});
  EXPECT_NEAR(q.x, n * 1 / -4.0f, 1e-6);
  EXPECT_NEAR(q.y, n * 2 / -4.0f, 1e-6);
  float last = 1e9f;
  for (float z = -0.6f; z > f; z -= 0.37f) {
    const float depth = vw::transform_projective(tp, {0, 0, z}).z;
    EXPECT_LT(depth, last);  // farther stays farther
    last = depth;
  }
}

TEST(Projection, CanonicalMapsTheFrustumToTheCube) {
  const vw::Frustum fr = *vw::asymmetric_frustum(-0.9f, 0.7f, 0.8f, -0.6f, 0.1f, 50.0f);
  const Mat4 can = vw::canonical_book(fr);
  for (float sx : {0.0f, 1.0f})
    for (float sy : {0.0f, 1.0f}) {
      const float x = sx ? fr.r : fr.l, y = sy ? fr.t : fr.b;
      const Vec3 near_corner = vw::transform_projective(can, {x, y, fr.n});
      EXPECT_TRUE(near_vec(near_corner, {sx ? 1.f : -1.f, sy ? 1.f : -1.f, 1.f}, 1e-5f));
      const float k = fr.f / fr.n;  // the far corner on the same ray
      const Vec3 far_corner = vw::transform_projective(can, {x * k, y * k, fr.f});
      EXPECT_TRUE(near_vec(far_corner, {sx ? 1.f : -1.f, sy ? 1.f : -1.f, -1.f}, 1e-4f));
    }
  EXPECT_TRUE(near_matrix(can, vw::scale_translate_tst(fr) * vw::perspective_tp(fr.n, fr.f), 0));
}

TEST(Projection, OpenXrAnglesPlaceTheEdgesOfTheView) {
  const float left = -0.8f, right = 0.6f, up = 0.7f, down = -0.9f;
  const vw::Frustum fr = *vw::asymmetric_frustum(left, right, up, down, 0.05f, 100.0f);
  const Mat4 can = vw::canonical_book(fr);
  // A ray at the left angle from the view axis hits the left edge, x = -1.
  const Vec3 left_ray{std::tan(left) * 3, 0, -3}, up_ray{0, std::tan(up) * 3, -3};
  EXPECT_NEAR(vw::transform_projective(can, left_ray).x, -1, 1e-5);
  EXPECT_NEAR(vw::transform_projective(can, up_ray).y, 1, 1e-5);
  EXPECT_FALSE(vw::asymmetric_frustum(0.5f, -0.5f, 0.5f, -0.5f, 0.1f, 10).has_value());
  EXPECT_FALSE(vw::asymmetric_frustum(-2.0f, 0.5f, 0.5f, -0.5f, 0.1f, 10).has_value());
  EXPECT_FALSE(vw::symmetric_frustum(1.0f, 1.5f, 0.0f, 10).has_value());
  EXPECT_FALSE(vw::symmetric_frustum(1.0f, 1.5f, 1.0f, 0.5f).has_value());
  EXPECT_FALSE(vw::symmetric_frustum(0.0f, 1.5f, 0.1f, 10).has_value());
}

// Each GPU convention against GLM's own matrices for that API.
TEST(Projection, ConventionsMatchGlm) {
  const float fov = vw::radians(70), aspect = 16.0f / 9, near_d = 0.1f, far_d = 100.0f;
  const vw::Frustum sym = *vw::symmetric_frustum(fov, aspect, near_d, far_d);
  EXPECT_TRUE(near_matrix(vw::canonical(sym, Convention::OpenGL),
                          glm::perspectiveRH_NO(fov, aspect, near_d, far_d), 1e-5f));
  EXPECT_TRUE(near_matrix(vw::canonical(sym, Convention::Vulkan),
                          glm::perspectiveRH_ZO(fov, aspect, near_d, far_d), 1e-5f));
  const vw::Frustum fr = *vw::asymmetric_frustum(-0.9f, 0.7f, 0.8f, -0.6f, near_d, far_d);
  EXPECT_TRUE(near_matrix(vw::canonical(fr, Convention::OpenGL),
                          glm::frustumRH_NO(fr.l, fr.r, fr.b, fr.t, near_d, far_d), 1e-5f));
  EXPECT_TRUE(near_matrix(vw::canonical(fr, Convention::Vulkan),
                          glm::frustumRH_ZO(fr.l, fr.r, fr.b, fr.t, near_d, far_d), 1e-5f));
  // Same x and y as the book after the division; depth ranges differ as documented.
  std::mt19937 rng(43);
  for (int i = 0; i < 1000; ++i) {
    const Vec3 p{vwtest::random_vec(rng, 2).x, vwtest::random_vec(rng, 2).y,
                 -std::uniform_real_distribution<float>(near_d, far_d)(rng)};
    const Vec3 book = vw::transform_projective(vw::canonical(fr, Convention::Book), p);
    const Vec3 gl = vw::transform_projective(vw::canonical(fr, Convention::OpenGL), p);
    const Vec3 vk = vw::transform_projective(vw::canonical(fr, Convention::Vulkan), p);
    EXPECT_NEAR(book.x, gl.x, 1e-4);
    EXPECT_NEAR(book.y, vk.y, 1e-4);
    EXPECT_NEAR(book.z, -gl.z, 1e-4);
    EXPECT_NEAR(vk.z, 0.5f * (gl.z + 1), 1e-4);
  }
  EXPECT_NEAR(vw::transform_projective(vw::canonical(fr, Convention::OpenGL), {0, 0, -near_d}).z,
              -1, 1e-5);
  EXPECT_NEAR(vw::transform_projective(vw::canonical(fr, Convention::Vulkan), {0, 0, -far_d}).z, 1,
              1e-4);
}

TEST(Viewport, Book349PutsPixelCentresOnIntegers) {
  const int m = 1920, n = 1080;
  const Mat4 vp = vw::viewport(m, n);
  EXPECT_TRUE(near_vec(vw::transform_point(vp, {-1, -1, 0.3f}), {-0.5f, -0.5f, 0.3f}, 1e-4f));
  EXPECT_TRUE(near_vec(vw::transform_point(vp, {1, 1, 0}), {m - 0.5f, n - 0.5f, 0}, 1e-3f));
  EXPECT_TRUE(
      near_vec(vw::transform_point(vp, {0, 0, 0}), {(m - 1) / 2.0f, (n - 1) / 2.0f, 0}, 1e-3f));
  // OpenGL: edges on integers, depth to [0, 1]; Vulkan: origin at the top-left.
  EXPECT_TRUE(near_vec(vw::transform_point(vw::viewport(m, n, Convention::OpenGL), {-1, -1, -1}),
                       {0, 0, 0}, 1e-4f));
  EXPECT_TRUE(near_vec(vw::transform_point(vw::viewport(m, n, Convention::Vulkan), {-1, 1, 0.5f}),
                       {0, 0, 0.5f}, 1e-4f));
}

TEST(Stereo, EyeOffsetsShiftModelsByHalfTheIpd) {
  const float t = 0.064f;
  EXPECT_TRUE(near_vec(vw::transform_point(vw::eye_offset_left(t), {0, 0, -1}), {t / 2, 0, -1}, 0));
  EXPECT_TRUE(
      near_vec(vw::transform_point(vw::eye_offset_right(t), {0, 0, -1}), {-t / 2, 0, -1}, 0));
  // T_left is the eye transform of an eye moved left by t/2 from the cyclopean one.
  EXPECT_TRUE(near_matrix(vw::eye_offset_left(t),
                          vw::eye_transform(Pose::translation({-t / 2, 0, 0})), 1e-7f));
}

// (3.41) and (3.51): points land on the pixels the chain predicts, for random heads.
TEST(Chain, ProjectedPointsLandOnPredictedPixels) {
  const int m = 1280, n = 720;
  const float fov = vw::radians(90), ipd = 0.064f;
  const vw::Frustum fr = *vw::symmetric_frustum(fov, float(m) / n, 0.1f, 100.0f);
  std::mt19937 rng(44);
  for (int i = 0; i < 2000; ++i) {
    const Pose head = vwtest::random_pose(rng);
    const vw::ViewChain v = vw::view_chain(head, fr, m, n, ipd);
    // A model point D metres ahead of the head and (x, y) off the axis, placed by a random T_rb.
    const float depth = std::uniform_real_distribution<float>(1, 20)(rng);
    const Vec3 off = vwtest::random_vec(rng, 0.5f);
    const Vec3 world = head.apply({off.x, off.y, -depth});
    const Pose model = vwtest::random_pose(rng);
    const Vec3 local = model.to_local(world);
    const Mat4 t_rb = model.matrix();
    // By hand: (3.40) onto the near plane, then scale to [-1, 1] and to pixels (3.49).
    auto pixel = [&](float eye_x) {
      const vw::Vec2 s = vw::perspective_project({eye_x, off.y, -depth}, fr.n);
      return vw::Vec2((m / 2.0f) * (s.x / fr.r) + (m - 1) / 2.0f,
                      (n / 2.0f) * (s.y / fr.t) + (n - 1) / 2.0f);
    };
    const Vec3 c = vw::transform_projective(v.cyclopean_chain() * t_rb, local);
    const Vec3 l = vw::transform_projective(v.left_chain() * t_rb, local);
    const Vec3 r = vw::transform_projective(v.right_chain() * t_rb, local);
    EXPECT_NEAR(c.x, pixel(off.x).x, 0.05) << i;
    EXPECT_NEAR(c.y, pixel(off.x).y, 0.05) << i;
    EXPECT_NEAR(l.x, pixel(off.x + ipd / 2).x, 0.05) << i;
    EXPECT_NEAR(r.x, pixel(off.x - ipd / 2).x, 0.05) << i;
    // Disparity m N t / (2 r D): the left eye sees the point further right.
    EXPECT_NEAR(l.x - r.x, m * 0.1f * ipd / (2 * fr.r * depth), 0.05) << i;
    EXPECT_GT(c.z, -1.0f);
    EXPECT_LT(c.z, 1.0f);
  }
}
