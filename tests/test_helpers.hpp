#pragma once
// Shared by the tests: random rotations and poses, and matrix comparison with a message.
#include <random>
#include <sstream>
#include <string>

#include <gtest/gtest.h>

#include "vw/geometry/pose.hpp"
#include "vw/geometry/quaternion.hpp"
#include "vw/geometry/types.hpp"

namespace vwtest {

// Uniform random unit quaternion (Shoemake's method).
inline vw::Quat random_quat(std::mt19937& rng) {
  std::uniform_real_distribution<float> u(0.0f, 1.0f);
  const float u1 = u(rng), u2 = u(rng) * 2 * vw::kPi, u3 = u(rng) * 2 * vw::kPi;
  const float s1 = std::sqrt(1 - u1), s2 = std::sqrt(u1);
  return {s2 * std::cos(u3), s1 * std::sin(u2), s1 * std::cos(u2), s2 * std::sin(u3)};
}

inline vw::Vec3 random_vec(std::mt19937& rng, float range = 10.0f) {
  std::uniform_real_distribution<float> u(-range, range);
  return {u(rng), u(rng), u(rng)};
}

inline vw::Pose random_pose(std::mt19937& rng) {
  return {random_quat(rng), random_vec(rng)};
}

template <class M>
::testing::AssertionResult near_matrix(const M& a, const M& b, float tol) {
  constexpr int n = M::length();
  float worst = 0;
  for (int c = 0; c < n; ++c)
    for (int r = 0; r < n; ++r) worst = std::max(worst, std::fabs(a[c][r] - b[c][r]));
  if (worst <= tol) return ::testing::AssertionSuccess();
  std::ostringstream s;
  s << "matrices differ by " << worst << " (tolerance " << tol << ")\n";
  for (int r = 0; r < n; ++r) {
    for (int c = 0; c < n; ++c) s << a[c][r] << " ";
    s << "   |   ";
    for (int c = 0; c < n; ++c) s << b[c][r] << " ";
    s << "\n";
  }
  return ::testing::AssertionFailure() << s.str();
}

inline ::testing::AssertionResult near_vec(const vw::Vec3& a, const vw::Vec3& b, float tol) {
  const float d = std::max({std::fabs(a.x - b.x), std::fabs(a.y - b.y), std::fabs(a.z - b.z)});
  if (d <= tol) return ::testing::AssertionSuccess();
  return ::testing::AssertionFailure() << "(" << a.x << ", " << a.y << ", " << a.z << ") vs ("
                                       << b.x << ", " << b.y << ", " << b.z << "), off by " << d;
}

}  // namespace vwtest
