#pragma once
// Closest point on a triangle to a point (Ericson, Real-Time Collision Detection, 5.1.5), and
// which feature it lies on: contacts need to know whether the face normal applies.

#include "vw/geometry/types.hpp"

namespace vw {

enum class TriangleFeature : unsigned char {
  Face,
  EdgeAB,
  EdgeBC,
  EdgeCA,
  VertexA,
  VertexB,
  VertexC
};

struct TriangleClosest {
  Vec3 point;
  TriangleFeature feature;
};

TriangleClosest closest_point_on_triangle(const Vec3& p, const Vec3& a, const Vec3& b,
                                          const Vec3& c);

}  // namespace vw
