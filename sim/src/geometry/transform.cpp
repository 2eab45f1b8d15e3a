#include "vw/geometry/transform.hpp"

#include <glm/matrix.hpp>

namespace vw {

Mat4 translation_matrix(const Vec3& t) {
  Mat4 m(1.0f);
  m[3] = Vec4(t, 1.0f);
  return m;
}

Mat4 rigid_matrix(const Mat3& r, const Vec3& t) {
  Mat4 m(r);
  m[3] = Vec4(t, 1.0f);
  return m;
}

Mat4 rigid_inverse(const Mat4& m) {
  // (3.26): R^T times the translation by -t, i.e. [R^T | -R^T t].
  const Mat3 rt = glm::transpose(Mat3(m));
  return rigid_matrix(rt, -(rt * Vec3(m[3])));
}

Vec4 transform(const Mat4& m, const Vec4& x) {
  return m * x;
}

Vec3 transform_point(const Mat4& m, const Vec3& x) {
  return Vec3(m * Vec4(x, 1.0f));
}

Vec3 transform_projective(const Mat4& m, const Vec3& x) {
  const Vec4 h = m * Vec4(x, 1.0f);
  return Vec3(h) / h.w;
}

}  // namespace vw
