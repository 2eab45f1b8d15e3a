#pragma once
// Rotation matrices of section 3.2: 2D (3.13), yaw/pitch/roll (3.16)-(3.19), the three rules
// a rotation must satisfy (3.9)-(3.11), and the kinematic singularity (3.27).

#include <string>

#include "vw/geometry/types.hpp"

namespace vw {

// (3.13): counter-clockwise rotation of the plane by theta.
Mat2 rotation_2d(float theta);

// (3.16) roll about z, (3.17) pitch about x, (3.18) yaw about y; counter-clockwise.
Mat3 roll_z(float gamma);
Mat3 pitch_x(float beta);
Mat3 yaw_y(float alpha);

struct YawPitchRoll {
  float yaw = 0;    // alpha, about y, in (-pi, pi]
  float pitch = 0;  // beta, about x, in [-pi/2, pi/2]
  float roll = 0;   // gamma, about z, in (-pi, pi]; 0 at the singularity
};

// (3.19): R = R_y(yaw) R_x(pitch) R_z(roll); roll is applied first.
Mat3 rotation_ypr(float yaw, float pitch, float roll);
inline Mat3 rotation_ypr(const YawPitchRoll& a) {
  return rotation_ypr(a.yaw, a.pitch, a.roll);
}

struct YprResult {
  YawPitchRoll angles;
  // Pitch within `tolerance` radians of +-pi/2: yaw and roll share one degree of freedom (3.27),
  // so roll is set to 0 and yaw carries alpha - gamma (pitch +pi/2) or alpha + gamma (-pi/2).
  bool gimbal_lock = false;
};
inline constexpr float kGimbalLockTolerance = 1e-3f;  // radians of pitch from +-pi/2

// Inverse of (3.19) for a rotation matrix. Ranges as in YawPitchRoll.
YprResult to_ypr(const Mat3& r, float tolerance = kGimbalLockTolerance);

// The three rules (3.9)-(3.11), extended to 3D: which one a matrix breaks, and by how much.
struct RotationCheck {
  bool unit_columns = true;        // rule 1: no stretching (3.9)
  bool orthogonal_columns = true;  // rule 2: no shearing (3.10), (3.15)
  bool no_mirror = true;           // rule 3: det = +1, not -1 (3.11)
  float max_length_error = 0;      // max | |column| - 1 |
  float max_dot = 0;               // max |column_i . column_j|, i != j
  float determinant = 0;
  bool valid() const { return unit_columns && orthogonal_columns && no_mirror; }
  // Empty when valid; otherwise names every rule broken, with its measured value.
  std::string describe() const;
};
inline constexpr float kRotationTolerance = 1e-4f;

RotationCheck check_rotation(const Mat3& m, float tolerance = kRotationTolerance);
RotationCheck check_rotation(const Mat2& m, float tolerance = kRotationTolerance);

// Nearest rotation to a matrix that has drifted (e.g. after many products): the orthogonal
// polar factor, by Newton's iteration R <- (R + R^-T) / 2. Needs det(m) > 0.
Result<Mat3> orthonormalize(const Mat3& m);

}  // namespace vw
