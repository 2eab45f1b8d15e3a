#include "vw/geometry/rotation.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>

#include <glm/geometric.hpp>
#include <glm/matrix.hpp>

namespace vw {

Mat3 mat3_rows(float m00, float m01, float m02, float m10, float m11, float m12, float m20,
               float m21, float m22) {
  // glm::mat3's constructor takes columns.
  return Mat3(m00, m10, m20, m01, m11, m21, m02, m12, m22);
}

Mat4 mat4_rows(const float (&rows)[4][4]) {
  Mat4 m(0.0f);
  for (int r = 0; r < 4; ++r)
    for (int c = 0; c < 4; ++c) m[c][r] = rows[r][c];
  return m;
}

Mat2 rotation_2d(float theta) {
  const float c = std::cos(theta), s = std::sin(theta);
  return Mat2(c, s, -s, c);  // columns (c, s) and (-s, c): (3.13)
}

Mat3 roll_z(float gamma) {
  const float c = std::cos(gamma), s = std::sin(gamma);
  return mat3_rows(c, -s, 0, s, c, 0, 0, 0, 1);
}

Mat3 pitch_x(float beta) {
  const float c = std::cos(beta), s = std::sin(beta);
  return mat3_rows(1, 0, 0, 0, c, -s, 0, s, c);
}

Mat3 yaw_y(float alpha) {
  const float c = std::cos(alpha), s = std::sin(alpha);
  return mat3_rows(c, 0, s, 0, 1, 0, -s, 0, c);
}

Mat3 rotation_ypr(float yaw, float pitch, float roll) {
  return yaw_y(yaw) * pitch_x(pitch) * roll_z(roll);
}

YprResult to_ypr(const Mat3& r, float tolerance) {
  // From (3.19): row 1 of R is (cb sg, cb cg, -sb); column 2 is (sa cb, -sb, ca cb).
  YprResult out;
  const double m12 = at(r, 1, 2);
  const double cos_pitch = std::hypot(static_cast<double>(at(r, 1, 0)), at(r, 1, 1));
  const double pitch = std::atan2(-m12, cos_pitch);
  out.angles.pitch = static_cast<float>(pitch);
  if (cos_pitch < std::sin(static_cast<double>(tolerance))) {
    // (3.27): only alpha -+ gamma is determined; put it all in yaw. With gamma = 0,
    // row 0 is (cos a, sin a sin b, .), so sin a = m01 * sign(sin b).
    out.gimbal_lock = true;
    const double sb = pitch > 0 ? 1.0 : -1.0;
    out.angles.yaw = static_cast<float>(std::atan2(sb * at(r, 0, 1), at(r, 0, 0)));
    out.angles.roll = 0.0f;
  } else {
    out.angles.yaw = static_cast<float>(std::atan2(at(r, 0, 2), at(r, 2, 2)));
    out.angles.roll = static_cast<float>(std::atan2(at(r, 1, 0), at(r, 1, 1)));
  }
  // atan2 returns [-pi, pi]; fold -pi onto pi so each range is half-open as documented.
  if (out.angles.yaw <= -kPi) out.angles.yaw = kPi;
  if (out.angles.roll <= -kPi) out.angles.roll = kPi;
  return out;
}

namespace {

template <int N, class M>
RotationCheck check_columns(const M& m, float det, float tolerance) {
  RotationCheck out;
  for (int i = 0; i < N; ++i) {
    out.max_length_error = std::max(out.max_length_error, std::fabs(glm::length(m[i]) - 1.0f));
    for (int j = i + 1; j < N; ++j) {
      out.max_dot = std::max(out.max_dot, std::fabs(glm::dot(m[i], m[j])));
    }
  }
  out.determinant = det;
  out.unit_columns = out.max_length_error <= tolerance;
  out.orthogonal_columns = out.max_dot <= tolerance;
  out.no_mirror = det > 0.0f;
  return out;
}

}  // namespace

RotationCheck check_rotation(const Mat3& m, float tolerance) {
  return check_columns<3>(m, glm::determinant(m), tolerance);
}

RotationCheck check_rotation(const Mat2& m, float tolerance) {
  return check_columns<2>(m, glm::determinant(m), tolerance);
}

std::string RotationCheck::describe() const {
  std::string out;
  char buf[160];
  if (!unit_columns) {
    std::snprintf(buf, sizeof buf, "a column is not unit length (stretching; off by %.3g)",
                  static_cast<double>(max_length_error));
    out += buf;
  }
  if (!orthogonal_columns) {
    std::snprintf(buf, sizeof buf, "%scolumns are not perpendicular (shearing; dot %.3g)",
                  out.empty() ? "" : "; ", static_cast<double>(max_dot));
    out += buf;
  }
  if (!no_mirror) {
    std::snprintf(buf, sizeof buf, "%sdeterminant is %.3g, not +1 (%s)", out.empty() ? "" : "; ",
                  static_cast<double>(determinant),
                  determinant < 0 ? "a mirror image" : "singular");
    out += buf;
  }
  return out;
}

Result<Mat3> orthonormalize(const Mat3& m) {
  const float det = glm::determinant(m);
  if (!(det > 1e-12f)) {
    return fail(det < 0 ? "cannot orthonormalise a mirror image (det < 0)"
                        : "cannot orthonormalise a singular or non-finite matrix");
  }
  // Newton's polar iteration in double converges quadratically from any non-singular start.
  glm::dmat3 r(m);
  for (int i = 0; i < 30; ++i) {
    const glm::dmat3 next = 0.5 * (r + glm::transpose(glm::inverse(r)));
    double change = 0;
    for (int c = 0; c < 3; ++c) change = std::max(change, glm::length(next[c] - r[c]));
    r = next;
    if (change < 1e-15) break;
  }
  return Mat3(r);
}

}  // namespace vw
