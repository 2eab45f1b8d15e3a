#pragma once
// Procedural models, coherent by construction (section 3.1): shared vertices, no duplicates,
// counter-clockwise seen from outside. Centred at the origin, y up, metres. Bad parameters
// (non-positive or non-finite sizes, too few segments) return an error naming the parameter.

#include <cstdint>

#include "vw/geometry/mesh.hpp"
#include "vw/geometry/types.hpp"

namespace vw::primitives {

// 8 vertices, 12 triangles.
Result<Mesh> box(Vec3 half_extents);
// Poles are single vertices; segments >= 3 around y, rings >= 2 from pole to pole.
Result<Mesh> uv_sphere(float radius, std::uint32_t segments, std::uint32_t rings);
// Icosahedron with each triangle split in four `subdivisions` times (20 * 4^s triangles, s <= 10).
Result<Mesh> ico_sphere(float radius, std::uint32_t subdivisions);
// Axis along y from -half_height to +half_height; caps fanned from a centre vertex.
Result<Mesh> cylinder(float radius, float half_height, std::uint32_t segments);
// Cylinder of half_height with hemispherical ends; rings >= 1 latitude bands per hemisphere.
Result<Mesh> capsule(float radius, float half_height, std::uint32_t segments, std::uint32_t rings);
// Ring around y in the xz plane; major > minor so the tube does not pass through itself.
Result<Mesh> torus(float major_radius, float minor_radius, std::uint32_t major_segments,
                   std::uint32_t minor_segments);
// A floor: y = 0, normal +y, subdivisions >= 1 cells per side. Open and one-sided by nature, so
// NOT coherent: it has a boundary and no inside (check_mesh reports closed = false).
Result<Mesh> plane(float half_x, float half_z, std::uint32_t subdivisions);

}  // namespace vw::primitives
