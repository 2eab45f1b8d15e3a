#pragma once
// Viewing transforms of sections 3.4 and 3.5: T_eye (3.36) from a tracked pose or a look-at
// (3.37), (3.38); projections (3.40); T_p (3.45), T_st (3.47), T_can (3.48); T_vp (3.49);
// the stereo offsets T_left (3.50), T_right (3.52); the chains (3.41) and (3.51).
// The eye looks down -z; in the book's frustum n and f are negative z values.

#include "vw/geometry/pose.hpp"
#include "vw/geometry/types.hpp"

namespace vw {

// (3.36): the inverse of the eye's pose. The pose is where the eye is (e) and how it is turned
// (R_eye, whose columns are the eye's x-hat, y-hat, z-hat in the world).
Mat4 eye_transform(const Pose& eye_pose);
// R_eye and e from a look-at: c-hat = (p - e) / |p - e| (3.37), z-hat = -c-hat,
// x-hat = normalise(u x z-hat), y-hat = z-hat x x-hat (3.38; the book forgets to normalise x-hat
// when u is not perpendicular to c). Errors: target == eye, zero up, up parallel to the view.
Result<Pose> look_at_pose(const Vec3& eye, const Vec3& target, const Vec3& up);
Result<Mat4> look_at(const Vec3& eye, const Vec3& target, const Vec3& up);

// (3.40): perspective projection onto the screen z = d (d < 0 in front of the eye); and the
// orthographic projection (x, y, z) -> (x, y, 0).
Vec2 perspective_project(const Vec3& p_eye, float d);
Vec3 orthographic_project(const Vec3& p_eye);

// The frustum of Figure 3.18 in the book's terms: the screen rectangle [l, r] x [b, t] in the
// near plane z = n, far plane z = f, with f < n < 0.
struct Frustum {
  float l, r, b, t, n, f;
};
// Symmetric: vertical field of view (radians, 0..pi) and aspect = width / height; near and far
// as positive distances (0 < near < far).
Result<Frustum> symmetric_frustum(float fov_y, float aspect, float near_dist, float far_dist);
// OpenXR-style: four angles from the view axis (radians), left and down negative,
// each in (-pi/2, pi/2) with left < right and down < up.
Result<Frustum> asymmetric_frustum(float angle_left, float angle_right, float angle_up,
                                   float angle_down, float near_dist, float far_dist);

// (3.45), (3.47), (3.48): near plane -> depth +1, far plane -> depth -1, after division.
Mat4 perspective_tp(float n, float f);
Mat4 scale_translate_tst(const Frustum& fr);
Mat4 canonical_book(const Frustum& fr);

// The projection conventions of real renderers, beside the book's. Both map x, y exactly as the
// book does; they differ in depth: OpenGL near -> -1, far -> +1 (glm::frustumRH_NO); Vulkan and
// Direct3D near -> 0, far -> 1 (glm::frustumRH_ZO). Vulkan's framebuffer y points down: its
// viewport below flips y (as a negative-height VkViewport does).
enum class Convention { Book, OpenGL, Vulkan };
Mat4 canonical(const Frustum& fr, Convention c);
// (3.49) for Book: pixel (0, 0) at the lower left, centres on integers, depth unchanged.
// OpenGL: glViewport + glDepthRange(0, 1), lower-left origin, pixel edges on integers.
// Vulkan: top-left origin, depth unchanged (already 0..1).
Mat4 viewport(int width, int height, Convention c = Convention::Book);

inline constexpr float kDefaultIpd = 0.064f;  // metres, the average interpupillary distance
// (3.50) and (3.52): shift the models right (left eye) or left (right eye) by ipd / 2.
Mat4 eye_offset_left(float ipd = kDefaultIpd);
Mat4 eye_offset_right(float ipd = kDefaultIpd);

// What one display needs to view the world: (3.41) and (3.51) without T_rb.
struct ViewChain {
  Mat4 eye, canonical, viewport, left, right;
  Mat4 cyclopean_chain() const { return viewport * canonical * eye; }
  Mat4 left_chain() const { return viewport * canonical * left * eye; }
  Mat4 right_chain() const { return viewport * canonical * right * eye; }
};
ViewChain view_chain(const Pose& eye_pose, const Frustum& fr, int width, int height,
                     float ipd = kDefaultIpd, Convention c = Convention::Book);

}  // namespace vw
