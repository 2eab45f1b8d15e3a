#pragma once
// Is a model coherent (section 3.1)? "Every edge borders exactly two triangles and no triangles
// intersect unless they are adjacent along the surface": only then is inside vs outside defined.

#include <cstdint>
#include <optional>

#include "vw/geometry/mesh.hpp"
#include "vw/geometry/types.hpp"

namespace vw {

struct MeshReport {
  std::uint32_t vertices = 0;             // size of the vertex array
  std::uint32_t referenced_vertices = 0;  // vertices used by a triangle (these count in chi)
  std::uint32_t triangles = 0;
  std::uint32_t edges = 0;                 // unique undirected edges
  std::uint32_t boundary_edges = 0;        // edges with one triangle
  std::uint32_t nonmanifold_edges = 0;     // edges with more than two triangles
  std::uint32_t misoriented_edges = 0;     // edges whose two triangles run the same way
  std::uint32_t nonmanifold_vertices = 0;  // faces around it are not one oriented fan
  std::uint32_t degenerate_triangles = 0;  // repeated index or zero area
  bool closed = false;                     // has triangles, and every edge has at least two
  bool oriented = false;  // no directed edge used twice: interior edges once each way
  std::uint64_t self_intersections = 0;   // intersecting triangle pairs (see check_mesh)
  std::int64_t euler_characteristic = 0;  // referenced V - E + F
  // Sum over edge-connected components of (2 - chi_i) / 2; defined only when closed, oriented,
  // every vertex manifold and no repeated-index triangle (so each component is a closed surface).
  std::optional<std::int64_t> genus;
  std::optional<double> volume;  // closed and oriented: divergence theorem, > 0 if outward
  bool coherent = false;         // closed, no non-manifold edge, oriented, no self-intersection
};

// Out-of-range indices and non-finite coordinates are errors (see validate_mesh); everything
// else, however broken, is reported. Self-intersections: pairs of non-degenerate triangles that
// intersect, where triangles sharing a vertex or an edge count only if they overlap beyond it.
// Broad phase is an AABB tree, narrow phase Guigue-Devillers in double precision.
Result<MeshReport> check_mesh(const Mesh& mesh);

// The penny inside the dolphin: generalized winding number (sum of solid angles / 4 pi), which
// is exactly 0 or +-1 away from the surface of a coherent mesh. nullopt if the mesh is invalid
// or empty, the point lies on the surface, or the winding number is not near an integer (the
// mesh leaks). Does not re-check coherence: that is check_mesh's job, once per mesh.
std::optional<bool> point_inside(const Mesh& mesh, Vec3 p);

// Closed triangles (boundary included) intersect; exact-sign orientation tests in double.
// The triangles must be non-degenerate.
bool triangles_intersect(const Vec3& p1, const Vec3& q1, const Vec3& r1, const Vec3& p2,
                         const Vec3& q2, const Vec3& r2);

}  // namespace vw
