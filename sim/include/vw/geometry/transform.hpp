#pragma once
// Homogeneous transforms of section 3.2: translation (3.3), T_rb (3.21) and its inverse (3.26).

#include "vw/geometry/types.hpp"

namespace vw {

// (3.3) as a matrix: adds t to every point.
Mat4 translation_matrix(const Vec3& t);
// (3.21): rotation R followed by translation t.
Mat4 rigid_matrix(const Mat3& r, const Vec3& t);
// (3.26): [R^T | 0] [I | -t]. Only for rigid matrices (no checks: see pose_from_matrix).
Mat4 rigid_inverse(const Mat4& m);
// Homogeneous application and the division of (3.43).
Vec4 transform(const Mat4& m, const Vec4& x);
Vec3 transform_point(const Mat4& m, const Vec3& x);       // w = 1, no division
Vec3 transform_projective(const Mat4& m, const Vec3& x);  // w = 1, then divide by w (3.43)

}  // namespace vw
