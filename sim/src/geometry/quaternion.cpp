#include "vw/geometry/quaternion.hpp"

#include <algorithm>
#include <cmath>

#include <glm/geometric.hpp>

namespace vw {

float Quat::norm() const {
  return std::sqrt(a * a + b * b + c * c + d * d);
}

Result<Quat> normalize(const Quat& q) {
  const float n = q.norm();
  if (!std::isfinite(n)) return fail("quaternion has a non-finite component");
  if (n < 1e-12f) return fail("quaternion is zero: it represents no rotation");
  return Quat{q.a / n, q.b / n, q.c / n, q.d / n};
}

Quat canonical(const Quat& q) {
  const float lead = q.a != 0 ? q.a : q.b != 0 ? q.b : q.c != 0 ? q.c : q.d;
  Quat out = lead < 0 ? -q : q;
  // -0 components would print as "-0"; they are the same number.
  out.a += 0.0f, out.b += 0.0f, out.c += 0.0f, out.d += 0.0f;
  return out;
}

bool same_rotation(const Quat& q1, const Quat& q2, float tolerance) {
  return 1.0f - std::fabs(dot(q1, q2)) <= tolerance;
}

float angle_between(const Quat& q1, const Quat& q2) {
  // The relative rotation q2 q1^-1 has angle 2 atan2(|v|, |w|) on the shorter arc.
  const Quat r = q2 * conjugate(q1);
  return 2.0f * std::atan2(glm::length(r.vector()), std::fabs(r.a));
}

Result<Quat> from_axis_angle(const Vec3& axis, float theta) {
  if (!std::isfinite(theta) || !std::isfinite(axis.x) || !std::isfinite(axis.y) ||
      !std::isfinite(axis.z)) {
    return fail("axis-angle has a non-finite component");
  }
  const float len = glm::length(axis);
  if (len < 1e-12f) {
    if (theta == 0.0f) return Quat::identity();
    return fail("rotation axis is the zero vector");
  }
  return from_unit_axis_angle(axis / len, theta);
}

Quat from_unit_axis_angle(const Vec3& v, float theta) {
  // (3.30)
  const float s = std::sin(0.5f * theta);
  return {std::cos(0.5f * theta), v.x * s, v.y * s, v.z * s};
}

AxisAngle to_axis_angle(const Quat& q) {
  // (3.31): theta = 2 acos(a), v = (b, c, d) / sqrt(1 - a^2). atan2 keeps small angles exact.
  AxisAngle out;
  const Vec3 v = q.vector();
  const float s = glm::length(v);
  if (s < 1e-12f) {
    out.axis_defined = false;
    out.angle = 0.0f;
    return out;
  }
  out.axis = v / s;
  out.angle = 2.0f * std::atan2(s, q.a);
  return out;
}

Mat3 to_matrix(const Quat& h) {
  const float a = h.a, b = h.b, c = h.c, d = h.d;
  // (3.32)
  return mat3_rows(2 * (a * a + b * b) - 1, 2 * (b * c - a * d), 2 * (b * d + a * c),
                   2 * (b * c + a * d), 2 * (a * a + c * c) - 1, 2 * (c * d - a * b),
                   2 * (b * d - a * c), 2 * (c * d + a * b), 2 * (a * a + d * d) - 1);
}

Quat from_matrix(const Mat3& r) {
  // Shepperd: from (3.32), 4a^2 = 1 + tr, 4b^2 = 1 + m00 - m11 - m22, ...; divide by the largest
  // of the four so that no small, rounding-dominated square root is ever taken.
  const double m00 = at(r, 0, 0), m11 = at(r, 1, 1), m22 = at(r, 2, 2);
  const double m01 = at(r, 0, 1), m10 = at(r, 1, 0);
  const double m02 = at(r, 0, 2), m20 = at(r, 2, 0);
  const double m12 = at(r, 1, 2), m21 = at(r, 2, 1);
  const double tr = m00 + m11 + m22;
  double a, b, c, d;
  if (tr >= m00 && tr >= m11 && tr >= m22) {
    const double s = 2.0 * std::sqrt(std::max(0.0, 1.0 + tr));  // 4a
    a = 0.25 * s, b = (m21 - m12) / s, c = (m02 - m20) / s, d = (m10 - m01) / s;
  } else if (m00 >= m11 && m00 >= m22) {
    const double s = 2.0 * std::sqrt(std::max(0.0, 1.0 + m00 - m11 - m22));  // 4b
    a = (m21 - m12) / s, b = 0.25 * s, c = (m01 + m10) / s, d = (m02 + m20) / s;
  } else if (m11 >= m22) {
    const double s = 2.0 * std::sqrt(std::max(0.0, 1.0 - m00 + m11 - m22));  // 4c
    a = (m02 - m20) / s, b = (m01 + m10) / s, c = 0.25 * s, d = (m12 + m21) / s;
  } else {
    const double s = 2.0 * std::sqrt(std::max(0.0, 1.0 - m00 - m11 + m22));  // 4d
    a = (m10 - m01) / s, b = (m02 + m20) / s, c = (m12 + m21) / s, d = 0.25 * s;
  }
  const double n = std::sqrt(a * a + b * b + c * c + d * d);
  return canonical(Quat{static_cast<float>(a / n), static_cast<float>(b / n),
                        static_cast<float>(c / n), static_cast<float>(d / n)});
}

Vec3 rotate_sandwich(const Quat& q, const Vec3& p) {
  const Quat r = q * Quat{0, p.x, p.y, p.z} * conjugate(q);
  return r.vector();
}

Quat slerp(const Quat& q0, const Quat& q1_in, float t) {
  Quat q1 = q1_in;
  float cos_omega = dot(q0, q1);
  if (cos_omega < 0) q1 = -q1, cos_omega = -cos_omega;
  if (cos_omega > 0.9995f) return nlerp(q0, q1, t);  // sin(omega) ~ 0: linear is exact enough
  const float omega = std::acos(std::min(cos_omega, 1.0f));
  const float inv_sin = 1.0f / std::sin(omega);
  const float w0 = std::sin((1 - t) * omega) * inv_sin, w1 = std::sin(t * omega) * inv_sin;
  return normalize_fast(
      {w0 * q0.a + w1 * q1.a, w0 * q0.b + w1 * q1.b, w0 * q0.c + w1 * q1.c, w0 * q0.d + w1 * q1.d});
}

Quat nlerp(const Quat& q0, const Quat& q1_in, float t) {
  const Quat q1 = dot(q0, q1_in) < 0 ? -q1_in : q1_in;
  return normalize_fast({q0.a + t * (q1.a - q0.a), q0.b + t * (q1.b - q0.b),
                         q0.c + t * (q1.c - q0.c), q0.d + t * (q1.d - q0.d)});
}

}  // namespace vw
