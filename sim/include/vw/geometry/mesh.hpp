#pragma once
// Indexed triangle mesh (section 3.1): shared vertices, each triangle three indices,
// counter-clockwise seen from outside (outward normals by the right-hand rule).

#include <array>
#include <cstdint>
#include <vector>

#include "vw/geometry/types.hpp"

namespace vw {

using Triangle = std::array<std::uint32_t, 3>;

struct Mesh {
  std::vector<Vec3> vertices;
  std::vector<Triangle> triangles;
};

// The largest distance of a vertex from the mesh's own origin: the radius of the bounding sphere
// about a model's pose (0 for an empty mesh). Defined in mesh_check.cpp.
float origin_radius(const Mesh& mesh);

// What every mesh algorithm needs first: indices in range, finite coordinates, and counts that
// fit 32-bit half-edge indices. The error names the first offending triangle or vertex.
// Defined in mesh_check.cpp.
Result<void> validate_mesh(const Mesh& mesh);

}  // namespace vw
