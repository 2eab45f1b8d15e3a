#pragma once
// Doubly connected edge list (half-edge structure, section 3.1, figure 3.3) over a triangle mesh.
//
// Layout: the half-edges of face f are 3f, 3f+1, 3f+2 (from triangle[k] to triangle[(k+1)%3]), so
// face, next and prev of a face half-edge are arithmetic and only origin and twin are stored.
// Boundary half-edges follow from index 3F on; they have face == kInvalidIndex and store their
// next/prev along the boundary loop. Indices are uint32 into flat arrays, no pointers.
//
// Non-manifold input is represented, never rejected: an edge with more than two faces, or two
// faces that use it in the same direction (inconsistent orientation), has no unique twin, so
// twin() is kInvalidIndex there; the adjacency queries still see every face on such an edge.

#include <cstdint>
#include <span>
#include <vector>

#include "vw/geometry/mesh.hpp"
#include "vw/geometry/types.hpp"

namespace vw {

inline constexpr std::uint32_t kInvalidIndex = 0xFFFFFFFFu;

// What building the structure found; every count is of undirected edges unless said otherwise.
struct HalfEdgeStats {
  std::uint32_t edges = 0;                 // unique undirected edges {a, b}, a != b
  std::uint32_t boundary_edges = 0;        // edges with exactly one face
  std::uint32_t nonmanifold_edges = 0;     // edges with more than two faces
  std::uint32_t misoriented_edges = 0;     // edges with two faces using the same direction
  std::uint32_t boundary_loops = 0;        // closed cycles of boundary half-edges
  std::uint32_t nonmanifold_vertices = 0;  // incident faces are not one consistently oriented fan
  std::uint32_t degenerate_faces = 0;      // faces with a repeated vertex index
  std::uint32_t referenced_vertices = 0;   // vertices used by at least one face
};

class HalfEdgeMesh {
 public:
  // Fails (never crashes) on an index out of range or a mesh too large for 32-bit half-edges.
  static Result<HalfEdgeMesh> build(const Mesh& mesh);

  std::uint32_t vertex_count() const { return static_cast<std::uint32_t>(vertex_out_.size()); }
  std::uint32_t face_count() const { return face_count_; }
  std::uint32_t halfedge_count() const { return static_cast<std::uint32_t>(origin_.size()); }
  const HalfEdgeStats& stats() const { return stats_; }

  static std::uint32_t face_halfedge(std::uint32_t f, std::uint32_t k) { return 3 * f + k; }
  bool is_boundary(std::uint32_t h) const { return h >= 3 * face_count_; }

  std::uint32_t origin(std::uint32_t h) const { return origin_[h]; }
  std::uint32_t twin(std::uint32_t h) const {
    return (twin_[h] & kGroupTag) != 0 ? kInvalidIndex : twin_[h];
  }
  std::uint32_t face(std::uint32_t h) const { return is_boundary(h) ? kInvalidIndex : h / 3; }
  // kInvalidIndex for a boundary half-edge whose loop passes a non-manifold vertex.
  std::uint32_t next(std::uint32_t h) const {
    return is_boundary(h) ? boundary_next_[h - 3 * face_count_] : (h % 3 == 2 ? h - 2 : h + 1);
  }
  std::uint32_t prev(std::uint32_t h) const {
    return is_boundary(h) ? boundary_prev_[h - 3 * face_count_] : (h % 3 == 0 ? h + 2 : h - 1);
  }
  std::uint32_t target(std::uint32_t h) const {
    return is_boundary(h) ? origin_[twin_[h]] : origin_[next(h)];
  }
  // One outgoing half-edge of v: a boundary one if v is on a boundary; kInvalidIndex if unused.
  std::uint32_t vertex_halfedge(std::uint32_t v) const { return vertex_out_[v]; }
  // One face half-edge out of v for every face that uses v (once per face), in no order.
  std::span<const std::uint32_t> vertex_corners(std::uint32_t v) const {
    return {corners_.data() + corner_start_[v], corners_.data() + corner_start_[v + 1]};
  }

  // Adjacency queries (section 3.1), each in time proportional to its answer; `out` is
  // replaced, sorted ascending, without duplicates.
  void edge_adjacent_faces(std::uint32_t f, std::vector<std::uint32_t>& out) const;
  void vertex_adjacent_faces(std::uint32_t f, std::vector<std::uint32_t>& out) const;
  void faces_around_vertex(std::uint32_t v, std::vector<std::uint32_t>& out) const;
  void one_ring(std::uint32_t v, std::vector<std::uint32_t>& out) const;

 private:
  // Set in twin_ for a face half-edge without a unique twin: the low bits index groups_.
  static constexpr std::uint32_t kGroupTag = 0x80000000u;

  std::uint32_t face_count_ = 0;
  std::vector<std::uint32_t> origin_;  // per half-edge
  std::vector<std::uint32_t> twin_;    // per half-edge; kInvalidIndex, a twin, or tag|group
  std::vector<std::uint32_t> boundary_next_, boundary_prev_;  // per boundary half-edge
  std::vector<std::uint32_t> vertex_out_;                     // per vertex
  std::vector<std::uint32_t> corner_start_, corners_;         // vertex -> face half-edges (CSR)
  std::vector<std::uint32_t> group_start_, group_members_;    // non-manifold edge -> half-edges
  HalfEdgeStats stats_;
};

}  // namespace vw
