#pragma once
// The one conversion between vw::Quat (a, b, c, d) = (w, x, y, z) and glm::quat, which is
// constructed as quat(w, x, y, z) but stored x, y, z, w. Kept apart so that GLM's quaternion
// templates are compiled only where they are used.

#include <glm/gtc/quaternion.hpp>

#include "vw/geometry/quaternion.hpp"

namespace vw {
inline glm::quat to_glm(const Quat& q) {
  return glm::quat(q.a, q.b, q.c, q.d);
}
inline Quat from_glm(const glm::quat& g) {
  return {g.w, g.x, g.y, g.z};
}
}  // namespace vw
