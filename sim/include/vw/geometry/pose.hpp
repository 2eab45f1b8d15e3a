#pragma once
// The pose: unit quaternion + position, the currency of the whole system. As a transform it is
// T_rb of (3.21): rotate first, then translate. Two interpretations (Figure 3.4):
//   apply(p)        moves the model: p' = R p + t           (the model moved in the world)
//   inverse()       moves the frame: p' = R^T (p - t)       (the world seen from the model)

#include "vw/geometry/quaternion.hpp"
#include "vw/geometry/types.hpp"

namespace vw {

struct Pose {
  Quat q = Quat::identity();
  Vec3 p{0, 0, 0};

  static Pose identity() { return {}; }
  static Pose translation(const Vec3& t) { return {Quat::identity(), t}; }

  Vec3 apply(const Vec3& x) const { return rotate(q, x) + p; }
  Vec3 apply_direction(const Vec3& v) const { return rotate(q, v); }
  // (3.26): undo the translation first, then the rotation.
  Pose inverse() const;
  Vec3 to_local(const Vec3& x) const { return rotate(conjugate(q), x - p); }
  // (3.21): the 4x4 homogeneous matrix T_rb.
  Mat4 matrix() const;
};

// Composition: (a * b).apply(x) == a.apply(b.apply(x)); b acts first, as matrices read (3.24).
Pose operator*(const Pose& a, const Pose& b);

// From a 4x4 rigid-body matrix; an error names the rule its rotation part breaks, or a bottom
// row other than (0, 0, 0, 1).
Result<Pose> pose_from_matrix(const Mat4& m);

// Interpolation between poses: slerp of orientation on the shorter arc, linear position.
Pose interpolate(const Pose& a, const Pose& b, float t);

}  // namespace vw
