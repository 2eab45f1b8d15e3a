#pragma once
// Small helpers shared by the analytic-physics tests (test_physics_*.cpp).
#include <algorithm>
#include <cmath>
#include <string>

#include <gtest/gtest.h>
#include <glm/geometric.hpp>

#include "vw/geometry/primitives.hpp"
#include "vw/world/world.hpp"

namespace vw::physics_test {

inline MeshId box_mesh(World& w, Vec3 half, const std::string& name) {
  return *w.add_mesh(name, *primitives::box(half));
}
inline MeshId ball_mesh(World& w, float r, const std::string& name = "ball") {
  return *w.add_mesh(name, *primitives::ico_sphere(r, 3));
}

inline ModelId add_model(World& w, const std::string& name, MeshId mesh, const Pose& pose,
                         ModelKind kind, float restitution = 0.0f, float friction = 0.6f) {
  ModelDef d;
  d.name = name;
  d.mesh = mesh;
  d.kind = kind;
  d.pose = pose;
  d.material.restitution = restitution;
  d.material.friction = friction;
  auto id = w.add_model(d);
  EXPECT_TRUE(id.has_value()) << (id ? "" : id.error().message);
  return id ? *id : ModelId{};
}

// The angle between two directions, degrees.
inline float degrees_between(Vec3 a, Vec3 b) {
  const float c = glm::dot(glm::normalize(a), glm::normalize(b));
  return std::acos(std::clamp(c, -1.0f, 1.0f)) * 180.0f / 3.14159265f;
}

// A stationary box of half extent `half` centred at `centre`.
inline ModelId add_slab(World& w, const std::string& name, Vec3 half, Vec3 centre,
                        float restitution = 0.0f, float friction = 0.6f) {
  return add_model(w, name, box_mesh(w, half, name), Pose::translation(centre),
                   ModelKind::Stationary, restitution, friction);
}

}  // namespace vw::physics_test
