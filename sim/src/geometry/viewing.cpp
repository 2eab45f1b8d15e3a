#include "vw/geometry/viewing.hpp"

#include <cmath>
#include <string>

#include <glm/geometric.hpp>

#include "vw/geometry/quaternion.hpp"
#include "vw/geometry/transform.hpp"

namespace vw {

Mat4 eye_transform(const Pose& eye_pose) {
  // (3.36): [R_eye^T | 0] [I | -e]
  return rigid_inverse(eye_pose.matrix());
}

Result<Pose> look_at_pose(const Vec3& eye, const Vec3& target, const Vec3& up) {
  const Vec3 view = target - eye;
  const float dist = glm::length(view);
  if (!std::isfinite(dist)) return fail("look-at: eye or target is not finite");
  if (dist < 1e-6f) return fail("look-at: target is at the eye position; no view direction");
  const float up_len = glm::length(up);
  if (!std::isfinite(up_len) || up_len < 1e-6f) return fail("look-at: up vector is zero");
  const Vec3 c_hat = view / dist;  // (3.37)
  const Vec3 u_hat = up / up_len;
  const Vec3 z_hat = -c_hat;  // (3.38)
  const Vec3 x_raw = glm::cross(u_hat, z_hat);
  const float x_len = glm::length(x_raw);
  if (x_len < 1e-4f) {
    return fail("look-at: up vector is parallel to the view direction; choose another up");
  }
  const Vec3 x_hat = x_raw / x_len;  // the book omits this normalisation
  const Vec3 y_hat = glm::cross(z_hat, x_hat);
  const Mat3 r_eye(x_hat, y_hat, z_hat);  // columns (3.35)
  return Pose{from_matrix(r_eye), eye};
}

Result<Mat4> look_at(const Vec3& eye, const Vec3& target, const Vec3& up) {
  auto pose = look_at_pose(eye, target, up);
  if (!pose) return std::unexpected(pose.error());
  return eye_transform(*pose);
}

Vec2 perspective_project(const Vec3& p, float d) {
  return {d * p.x / p.z, d * p.y / p.z};
}

Vec3 orthographic_project(const Vec3& p) {
  return {p.x, p.y, 0.0f};
}

namespace {

Result<void> check_depths(float near_dist, float far_dist) {
  if (!std::isfinite(near_dist) || !(near_dist > 0)) {
    return fail("near distance must be a positive number, got " + std::to_string(near_dist));
  }
  if (!std::isfinite(far_dist) || !(far_dist > near_dist)) {
    return fail("far distance must be greater than near (" + std::to_string(near_dist) + "), got " +
                std::to_string(far_dist));
  }
  return {};
}

}  // namespace

Result<Frustum> symmetric_frustum(float fov_y, float aspect, float near_dist, float far_dist) {
  if (!std::isfinite(fov_y) || !(fov_y > 0) || !(fov_y < kPi)) {
    return fail("vertical field of view must be between 0 and 180 degrees");
  }
  if (!std::isfinite(aspect) || !(aspect > 0)) return fail("aspect ratio must be positive");
  if (auto ok = check_depths(near_dist, far_dist); !ok) return std::unexpected(ok.error());
  const float t = near_dist * std::tan(0.5f * fov_y);
  const float r = t * aspect;
  return Frustum{-r, r, -t, t, -near_dist, -far_dist};
}

Result<Frustum> asymmetric_frustum(float left, float right, float up, float down, float near_dist,
                                   float far_dist) {
  const float half = 0.5f * kPi;
  const float angles[4] = {left, right, up, down};
  const char* names[4] = {"left", "right", "up", "down"};
  for (int i = 0; i < 4; ++i) {
    if (!std::isfinite(angles[i]) || !(std::fabs(angles[i]) < half)) {
      return fail(std::string("field-of-view angle '") + names[i] +
                  "' must be strictly between -90 and 90 degrees");
    }
  }
  if (!(left < right)) return fail("field of view: left angle must be less than right angle");
  if (!(down < up)) return fail("field of view: down angle must be less than up angle");
  if (auto ok = check_depths(near_dist, far_dist); !ok) return std::unexpected(ok.error());
  return Frustum{near_dist * std::tan(left),
                 near_dist * std::tan(right),
                 near_dist * std::tan(down),
                 near_dist * std::tan(up),
                 -near_dist,
                 -far_dist};
}

Mat4 perspective_tp(float n, float f) {
  // (3.45)
  return mat4_rows({{n, 0, 0, 0}, {0, n, 0, 0}, {0, 0, n + f, -f * n}, {0, 0, 1, 0}});
}

Mat4 scale_translate_tst(const Frustum& fr) {
  const float l = fr.l, r = fr.r, b = fr.b, t = fr.t, n = fr.n, f = fr.f;
  // (3.47)
  return mat4_rows({{2 / (r - l), 0, 0, -(r + l) / (r - l)},
                    {0, 2 / (t - b), 0, -(t + b) / (t - b)},
                    {0, 0, 2 / (n - f), -(n + f) / (n - f)},
                    {0, 0, 0, 1}});
}

Mat4 canonical_book(const Frustum& fr) {
  return scale_translate_tst(fr) * perspective_tp(fr.n, fr.f);  // (3.48)
}

Mat4 canonical(const Frustum& fr, Convention c) {
  if (c == Convention::Book) return canonical_book(fr);
  const float l = fr.l, r = fr.r, b = fr.b, t = fr.t;
  const float near_d = -fr.n, far_d = -fr.f;
  // Clip-space w = -z (the eye looks down -z); x and y as in glFrustum.
  const float z_scale =
      c == Convention::OpenGL ? -(far_d + near_d) / (far_d - near_d) : -far_d / (far_d - near_d);
  const float z_shift = c == Convention::OpenGL ? -2 * far_d * near_d / (far_d - near_d)
                                                : -far_d * near_d / (far_d - near_d);
  return mat4_rows({{2 * near_d / (r - l), 0, (r + l) / (r - l), 0},
                    {0, 2 * near_d / (t - b), (t + b) / (t - b), 0},
                    {0, 0, z_scale, z_shift},
                    {0, 0, -1, 0}});
}

Mat4 viewport(int width, int height, Convention c) {
  const float m = static_cast<float>(width), n = static_cast<float>(height);
  switch (c) {
    case Convention::Book:  // (3.49)
      return mat4_rows(
          {{m / 2, 0, 0, (m - 1) / 2}, {0, n / 2, 0, (n - 1) / 2}, {0, 0, 1, 0}, {0, 0, 0, 1}});
    case Convention::OpenGL:
      return mat4_rows(
          {{m / 2, 0, 0, m / 2}, {0, n / 2, 0, n / 2}, {0, 0, 0.5f, 0.5f}, {0, 0, 0, 1}});
    case Convention::Vulkan:
      return mat4_rows({{m / 2, 0, 0, m / 2}, {0, -n / 2, 0, n / 2}, {0, 0, 1, 0}, {0, 0, 0, 1}});
  }
  return Mat4(1.0f);
}

Mat4 eye_offset_left(float ipd) {
  return translation_matrix({0.5f * ipd, 0, 0});
}  // (3.50)
Mat4 eye_offset_right(float ipd) {
  return translation_matrix({-0.5f * ipd, 0, 0});
}  // (3.52)

ViewChain view_chain(const Pose& eye_pose, const Frustum& fr, int width, int height, float ipd,
                     Convention c) {
  return {eye_transform(eye_pose), canonical(fr, c), viewport(width, height, c),
          eye_offset_left(ipd), eye_offset_right(ipd)};
}

}  // namespace vw
