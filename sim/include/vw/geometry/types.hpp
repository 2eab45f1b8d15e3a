#pragma once
// Basic vocabulary of the geometry core: right-handed, y up, metres, radians.
// Matrices act on column vectors. GLM matrices are column-major: m[col][row].

#include <expected>
#include <string>

#include <glm/mat2x2.hpp>
#include <glm/mat3x3.hpp>
#include <glm/mat4x4.hpp>
#include <glm/vec2.hpp>
#include <glm/vec3.hpp>
#include <glm/vec4.hpp>

namespace vw {

using Vec2 = glm::vec2;
using Vec3 = glm::vec3;
using Vec4 = glm::vec4;
using Mat2 = glm::mat2;
using Mat3 = glm::mat3;
using Mat4 = glm::mat4;

inline constexpr float kPi = 3.14159265358979323846f;

// A fallible result: the error says what is wrong in words a user can act on.
struct Error {
  std::string message;
};
template <class T>
using Result = std::expected<T, Error>;

inline std::unexpected<Error> fail(std::string message) {
  return std::unexpected<Error>(Error{std::move(message)});
}

// Book indexing (row i, column j, both from 0) over GLM's column-major storage.
inline float at(const Mat3& m, int row, int col) {
  return m[col][row];
}
inline float at(const Mat4& m, int row, int col) {
  return m[col][row];
}
inline float at(const Mat2& m, int row, int col) {
  return m[col][row];
}

// Build a matrix from its rows as printed in the book.
Mat3 mat3_rows(float m00, float m01, float m02, float m10, float m11, float m12, float m20,
               float m21, float m22);
Mat4 mat4_rows(const float (&rows)[4][4]);

inline float radians(float deg) {
  return deg * (kPi / 180.0f);
}
inline float degrees(float rad) {
  return rad * (180.0f / kPi);
}

}  // namespace vw
