#pragma once
// Mass properties of a solid bounded by a closed, consistently oriented mesh with uniform
// density (Eberly, "Polyhedral Mass Properties (Revisited)", i.e. Mirtich's surface integrals
// reduced to triangles). Used to give a movable model (section 3.1) its rigid-body inertia.

#include "vw/geometry/mesh.hpp"
#include "vw/geometry/types.hpp"

namespace vw {

struct MassProperties {
  float volume = 0;        // m^3
  float mass = 0;          // kg: density * volume
  Vec3 center_of_mass{0};  // in the mesh frame
  Mat3 inertia{0};         // kg m^2, about the centre of mass, axes of the mesh frame
};

// Errors: invalid mesh, open or inconsistently oriented or non-manifold surface, volume <= 0
// (inside-out), density not positive. Computed in double, relative to the bounding-box centre.
Result<MassProperties> mass_properties(const Mesh& mesh, float density = 1.0f);

}  // namespace vw
