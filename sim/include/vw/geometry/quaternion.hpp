#pragma once
// Unit quaternions of section 3.3. Components are (a, b, c, d) = (w, x, y, z) as in (3.28);
// q and -q are the same rotation. GLM's glm::quat stores x,y,z,w: to_glm / from_glm are the
// only place that converts.

#include <glm/gtc/quaternion.hpp>

#include <cmath>

#include "vw/geometry/types.hpp"

namespace vw {

struct Quat {
  float a = 1, b = 0, c = 0, d = 0;  // (w, x, y, z)

  static constexpr Quat identity() { return {1, 0, 0, 0}; }
  Vec3 vector() const { return {b, c, d}; }
  float norm() const;
  bool operator==(const Quat&) const = default;
};

// (3.33): the Hamilton product q1 * q2 (apply q2 first, then q1). Inline: the hot path.
inline Quat operator*(const Quat& q1, const Quat& q2) {
  return {q1.a * q2.a - q1.b * q2.b - q1.c * q2.c - q1.d * q2.d,
          q1.a * q2.b + q2.a * q1.b + q1.c * q2.d - q2.c * q1.d,
          q1.a * q2.c + q2.a * q1.c + q2.b * q1.d - q1.b * q2.d,
          q1.a * q2.d + q2.a * q1.d + q1.b * q2.c - q2.b * q1.c};
}
inline Quat operator-(const Quat& q) {
  return {-q.a, -q.b, -q.c, -q.d};
}
inline float dot(const Quat& q1, const Quat& q2) {
  return q1.a * q2.a + q1.b * q2.b + q1.c * q2.c + q1.d * q2.d;
}

// Figure 3.12: the inverse of a unit quaternion is its conjugate (a, -b, -c, -d).
inline Quat conjugate(const Quat& q) {
  return {q.a, -q.b, -q.c, -q.d};
}
inline Quat inverse(const Quat& q) {
  return conjugate(q);
}

// Unit length; an all-zero (or non-finite) quaternion is an error, not a NaN.
Result<Quat> normalize(const Quat& q);
// For a quaternion known to be near unit (hot paths): no checks.
inline Quat normalize_fast(const Quat& q) {
  const float inv = 1.0f / std::sqrt(q.a * q.a + q.b * q.b + q.c * q.c + q.d * q.d);
  return {q.a * inv, q.b * inv, q.c * inv, q.d * inv};
}

// Double cover: the representative with a > 0 (ties broken on b, then c, then d).
Quat canonical(const Quat& q);
// Same rotation up to sign: 1 - |q1 . q2| <= tolerance.
bool same_rotation(const Quat& q1, const Quat& q2, float tolerance = 1e-6f);
// Angle of the rotation taking q1 to q2 along the shorter arc, in [0, pi].
float angle_between(const Quat& q1, const Quat& q2);

// (3.30); the axis is normalised here. A zero axis is an error unless the angle is 0.
Result<Quat> from_axis_angle(const Vec3& axis, float theta);
// Hot-path form: axis must be unit length already.
Quat from_unit_axis_angle(const Vec3& unit_axis, float theta);

struct AxisAngle {
  Vec3 axis{1, 0, 0};  // unit; arbitrary (1,0,0) for the identity, where (3.31) breaks
  float angle = 0;     // in [0, 2pi); in [0, pi] when taken from a canonical quaternion
  bool axis_defined = true;
};
// (3.31), computed with atan2 so that it stays accurate near the identity.
AxisAngle to_axis_angle(const Quat& q);

// (3.32).
Mat3 to_matrix(const Quat& q);
// Inverse of (3.32), numerically stable for every trace (Shepperd's choice of the largest
// diagonal term). The input must be a rotation; the result is unit and canonical.
Quat from_matrix(const Mat3& r);

// (3.34): p' = q * p * q^-1 with p = (0, x, y, z); the book's form, for reference and tests.
Vec3 rotate_sandwich(const Quat& q, const Vec3& p);
// The same rotation with two cross products: t = 2 v x p, p' = p + a t + v x t.
inline Vec3 rotate(const Quat& q, const Vec3& p) {
  const Vec3 t{2.0f * (q.c * p.z - q.d * p.y), 2.0f * (q.d * p.x - q.b * p.z),
               2.0f * (q.b * p.y - q.c * p.x)};
  return {p.x + q.a * t.x + (q.c * t.z - q.d * t.y), p.y + q.a * t.y + (q.d * t.x - q.b * t.z),
          p.z + q.a * t.z + (q.b * t.y - q.c * t.x)};
}

// Interpolation along the shorter arc (q1 is flipped when q0 . q1 < 0).
Quat slerp(const Quat& q0, const Quat& q1, float t);
Quat nlerp(const Quat& q0, const Quat& q1, float t);

}  // namespace vw
