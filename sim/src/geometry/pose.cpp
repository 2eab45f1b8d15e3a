#include "vw/geometry/pose.hpp"

#include <cmath>

#include "vw/geometry/rotation.hpp"
#include "vw/geometry/transform.hpp"

namespace vw {

Pose Pose::inverse() const {
  const Quat qi = conjugate(q);
  return {qi, -rotate(qi, p)};
}

Mat4 Pose::matrix() const {
  return rigid_matrix(to_matrix(q), p);
}

Pose operator*(const Pose& a, const Pose& b) {
  // The product of unit quaternions is unit to rounding; long chains renormalise themselves.
  return {a.q * b.q, rotate(a.q, b.p) + a.p};
}

Result<Pose> pose_from_matrix(const Mat4& m) {
  if (at(m, 3, 0) != 0 || at(m, 3, 1) != 0 || at(m, 3, 2) != 0 || at(m, 3, 3) != 1) {
    return fail("bottom row of a rigid-body transform must be (0, 0, 0, 1)");
  }
  const Mat3 r(m);
  const RotationCheck check = check_rotation(r);
  if (!check.valid()) return fail("not a rotation: " + check.describe());
  return Pose{from_matrix(r), Vec3(m[3])};
}

Pose interpolate(const Pose& a, const Pose& b, float t) {
  return {slerp(a.q, b.q, t), a.p + t * (b.p - a.p)};
}

}  // namespace vw
