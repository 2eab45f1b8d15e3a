// Half-edge structure, coherence report, mass properties and procedural models (section 3.1).
#include <algorithm>
#include <cmath>
#include <random>
#include <set>
#include <string>
#include <utility>
#include <vector>

#include <gtest/gtest.h>

#include "vw/geometry/halfedge.hpp"
#include "vw/geometry/mass.hpp"
#include "vw/geometry/mesh.hpp"
#include "vw/geometry/mesh_check.hpp"
#include "vw/geometry/primitives.hpp"

namespace {

using vw::HalfEdgeMesh;
using vw::kInvalidIndex;
using vw::Mesh;
using vw::Triangle;
using vw::Vec3;
namespace prim = vw::primitives;

constexpr double kPiD = 3.14159265358979323846;

Mesh must(vw::Result<Mesh> m) {
  EXPECT_TRUE(m.has_value()) << (m ? "" : m.error().message);
  return m ? std::move(*m) : Mesh{};
}

vw::MeshReport report(const Mesh& m) {
  auto r = vw::check_mesh(m);
  EXPECT_TRUE(r.has_value()) << (r ? "" : r.error().message);
  return r ? *r : vw::MeshReport{};
}

Mesh translated(Mesh m, Vec3 d) {
  for (auto& v : m.vertices) v += d;
  return m;
}

Mesh merged(const Mesh& a, const Mesh& b) {
  Mesh m = a;
  const auto base = static_cast<std::uint32_t>(a.vertices.size());
  m.vertices.insert(m.vertices.end(), b.vertices.begin(), b.vertices.end());
  for (Triangle t : b.triangles) m.triangles.push_back({t[0] + base, t[1] + base, t[2] + base});
  return m;
}

struct Named {
  std::string name;
  Mesh mesh;
};

std::vector<Named> all_primitives() {
  return {{"box", must(prim::box({1.0f, 2.0f, 0.5f}))},
          {"uv_sphere", must(prim::uv_sphere(1.0f, 16, 8))},
          {"ico_sphere", must(prim::ico_sphere(1.0f, 2))},
          {"cylinder", must(prim::cylinder(0.5f, 1.0f, 12))},
          {"capsule", must(prim::capsule(0.5f, 1.0f, 12, 4))},
          {"torus", must(prim::torus(1.0f, 0.25f, 24, 12))},
          {"plane", must(prim::plane(2.0f, 1.0f, 4))}};
}

// Box with one triangle removed: a hole bounded by 3 edges.
Mesh open_box() {
  Mesh m = must(prim::box({1, 1, 1}));
  m.triangles.pop_back();
  return m;
}

// ---------------------------------------------------------------------------------------------
// Half-edge structure

void expect_invariants(const std::string& name, const Mesh& mesh) {
  SCOPED_TRACE(name);
  auto built = HalfEdgeMesh::build(mesh);
  ASSERT_TRUE(built.has_value()) << built.error().message;
  const HalfEdgeMesh& he = *built;
  ASSERT_EQ(he.face_count(), mesh.triangles.size());
  for (std::uint32_t h = 0; h < he.halfedge_count(); ++h) {
    const std::uint32_t t = he.twin(h);
    ASSERT_NE(t, kInvalidIndex) << "half-edge " << h;
    EXPECT_EQ(he.twin(t), h);
    EXPECT_EQ(he.origin(t), he.target(h));
    EXPECT_EQ(he.target(t), he.origin(h));
    ASSERT_NE(he.next(h), kInvalidIndex);
    ASSERT_NE(he.prev(h), kInvalidIndex);
    EXPECT_EQ(he.next(he.prev(h)), h);
    EXPECT_EQ(he.prev(he.next(h)), h);
    EXPECT_EQ(he.origin(he.next(h)), he.target(h));
    if (he.is_boundary(h)) {
      EXPECT_EQ(he.face(h), kInvalidIndex);
      EXPECT_FALSE(he.is_boundary(t)) << "two boundary half-edges are twins";
    } else {
      EXPECT_EQ(he.next(he.next(he.next(h))), h) << "face cycles have length 3";
      EXPECT_EQ(he.face(he.next(h)), he.face(h));
      const Triangle& tri = mesh.triangles[h / 3];
      EXPECT_EQ(he.origin(h), tri[h % 3]);
    }
  }
  for (std::uint32_t v = 0; v < he.vertex_count(); ++v) {
    const std::uint32_t h = he.vertex_halfedge(v);
    ASSERT_NE(h, kInvalidIndex);
    EXPECT_EQ(he.origin(h), v);
  }
  EXPECT_EQ(he.stats().nonmanifold_edges, 0u);
  EXPECT_EQ(he.stats().misoriented_edges, 0u);
  EXPECT_EQ(he.stats().nonmanifold_vertices, 0u);
}

TEST(HalfEdge, InvariantsHoldOnEveryPrimitive) {
  for (const auto& [name, mesh] : all_primitives()) expect_invariants(name, mesh);
  expect_invariants("open box", open_box());
}

TEST(HalfEdge, PlaneHasOneBoundaryLoopAroundItsRim) {
  const Mesh m = must(prim::plane(1, 1, 3));
  auto he = HalfEdgeMesh::build(m);
  ASSERT_TRUE(he);
  EXPECT_EQ(he->stats().boundary_edges, 12u);
  EXPECT_EQ(he->stats().boundary_loops, 1u);
  const std::uint32_t first = 3 * he->face_count();
  std::uint32_t h = first, steps = 0;
  do {
    h = he->next(h);
    ++steps;
  } while (h != first && steps < 100);
  EXPECT_EQ(steps, 12u);
}

TEST(HalfEdge, OpenBoxBoundaryIsOneLoopOfThree) {
  auto he = HalfEdgeMesh::build(open_box());
  ASSERT_TRUE(he);
  EXPECT_EQ(he->stats().boundary_edges, 3u);
  EXPECT_EQ(he->stats().boundary_loops, 1u);
  const std::uint32_t b = 3 * he->face_count();
  EXPECT_EQ(he->next(he->next(he->next(b))), b);
}

// Brute-force answers, O(F^2), for comparison.
std::vector<std::uint32_t> shared_faces(const Mesh& m, std::uint32_t f, int at_least) {
  std::vector<std::uint32_t> out;
  std::set<std::uint32_t> mine(m.triangles[f].begin(), m.triangles[f].end());
  for (std::uint32_t g = 0; g < m.triangles.size(); ++g) {
    if (g == f) continue;
    std::set<std::uint32_t> theirs(m.triangles[g].begin(), m.triangles[g].end());
    int common = 0;
    for (auto v : mine) common += theirs.count(v) ? 1 : 0;
    if (common >= at_least) out.push_back(g);
  }
  return out;
}

void expect_adjacency_matches_brute_force(const std::string& name, const Mesh& m) {
  SCOPED_TRACE(name);
  auto he = HalfEdgeMesh::build(m);
  ASSERT_TRUE(he) << he.error().message;
  std::vector<std::uint32_t> got;
  for (std::uint32_t f = 0; f < m.triangles.size(); ++f) {
    he->edge_adjacent_faces(f, got);
    EXPECT_EQ(got, shared_faces(m, f, 2)) << "edge neighbours of face " << f;
    he->vertex_adjacent_faces(f, got);
    EXPECT_EQ(got, shared_faces(m, f, 1)) << "vertex neighbours of face " << f;
  }
  for (std::uint32_t v = 0; v < m.vertices.size(); ++v) {
    std::vector<std::uint32_t> faces;
    std::set<std::uint32_t> ring;
    for (std::uint32_t f = 0; f < m.triangles.size(); ++f) {
      const Triangle& t = m.triangles[f];
      if (t[0] != v && t[1] != v && t[2] != v) continue;
      faces.push_back(f);
      for (auto w : t) {
        if (w != v) ring.insert(w);
      }
    }
    he->faces_around_vertex(v, got);
    EXPECT_EQ(got, faces) << "faces around vertex " << v;
    he->one_ring(v, got);
    EXPECT_EQ(got, std::vector<std::uint32_t>(ring.begin(), ring.end())) << "one-ring of " << v;
  }
}

// Three triangles on edge 0-1, a flipped pair, and a bow-tie vertex: every special case.
Mesh nonmanifold_soup() {
  Mesh m;
  m.vertices = {{0, 0, 0}, {1, 0, 0}, {0, 1, 0}, {0, -1, 0}, {0, 0, 1},
                {5, 0, 0}, {6, 0, 0}, {5, 1, 0}, {7, 1, 1},  {7, 2, 1}};
  m.triangles = {{0, 1, 2}, {1, 0, 3}, {0, 1, 4},  // edge 0-1 has three faces
                 {5, 6, 7}, {5, 6, 8},             // edge 5-6 used twice in one direction
                 {7, 8, 9}, {2, 5, 7}};            // vertex 7 joins fans
  return m;
}

TEST(HalfEdge, AdjacencyMatchesBruteForce) {
  for (const auto& [name, mesh] : all_primitives())
    expect_adjacency_matches_brute_force(name, mesh);
  expect_adjacency_matches_brute_force("open box", open_box());
  expect_adjacency_matches_brute_force("non-manifold soup", nonmanifold_soup());
}

TEST(HalfEdge, RandomSoupKeepsLinksConsistent) {
  std::mt19937 rng(11);
  auto pick = [&](std::uint32_t n) { return static_cast<std::uint32_t>(rng() % n); };
  for (int trial = 0; trial < 300; ++trial) {
    Mesh m;
    const std::uint32_t nv = 3 + pick(8);
    for (std::uint32_t i = 0; i < nv; ++i) {
      m.vertices.push_back({static_cast<float>(i), static_cast<float>(i * i % 5), 0.0f});
    }
    for (std::uint32_t f = 0, nf = pick(20); f < nf; ++f) {
      m.triangles.push_back({pick(nv), pick(nv), pick(nv)});
    }
    expect_adjacency_matches_brute_force("soup " + std::to_string(trial), m);
    auto he = HalfEdgeMesh::build(m);
    ASSERT_TRUE(he);
    for (std::uint32_t h = 0; h < he->halfedge_count(); ++h) {
      if (he->twin(h) != kInvalidIndex) {
        EXPECT_EQ(he->twin(he->twin(h)), h);
      }
      if (he->next(h) != kInvalidIndex) {
        EXPECT_EQ(he->prev(he->next(h)), h);
      }
      if (he->prev(h) != kInvalidIndex) {
        EXPECT_EQ(he->next(he->prev(h)), h);
      }
    }
  }
}

TEST(HalfEdge, NonManifoldEdgesAreCountedAndLeftWithoutTwin) {
  const Mesh m = nonmanifold_soup();
  auto he = HalfEdgeMesh::build(m);
  ASSERT_TRUE(he);
  EXPECT_EQ(he->stats().nonmanifold_edges, 1u);
  EXPECT_EQ(he->stats().misoriented_edges, 1u);
  EXPECT_EQ(he->twin(HalfEdgeMesh::face_halfedge(0, 0)), kInvalidIndex);  // 0->1, 3 faces
  EXPECT_EQ(he->twin(HalfEdgeMesh::face_halfedge(3, 0)), kInvalidIndex);  // 5->6 twice
  EXPECT_GT(he->stats().nonmanifold_vertices, 0u);
}

TEST(HalfEdge, OutOfRangeIndexIsAnError) {
  Mesh m = must(prim::box({1, 1, 1}));
  m.triangles[3][1] = 99;
  auto he = HalfEdgeMesh::build(m);
  ASSERT_FALSE(he);
  EXPECT_NE(he.error().message.find("triangle 3"), std::string::npos) << he.error().message;
  EXPECT_NE(he.error().message.find("vertex 99"), std::string::npos) << he.error().message;
}

TEST(HalfEdge, RepeatedIndexTriangleDoesNotBreakTheStructure) {
  Mesh m = must(prim::box({1, 1, 1}));
  m.triangles.push_back({0, 0, 1});
  m.triangles.push_back({2, 2, 2});
  auto he = HalfEdgeMesh::build(m);
  ASSERT_TRUE(he);
  EXPECT_EQ(he->stats().degenerate_faces, 2u);
  expect_adjacency_matches_brute_force("box with degenerate faces", m);
}

// ---------------------------------------------------------------------------------------------
// Coherence report

TEST(MeshCheck, BoxIsCoherent) {
  const auto r = report(must(prim::box({1.0f, 2.0f, 0.5f})));
  EXPECT_EQ(r.vertices, 8u);
  EXPECT_EQ(r.triangles, 12u);
  EXPECT_EQ(r.edges, 18u);
  EXPECT_EQ(r.boundary_edges, 0u);
  EXPECT_EQ(r.nonmanifold_edges, 0u);
  EXPECT_TRUE(r.closed);
  EXPECT_TRUE(r.oriented);
  EXPECT_EQ(r.self_intersections, 0u);
  EXPECT_EQ(r.euler_characteristic, 2);
  EXPECT_EQ(r.genus, 0);
  ASSERT_TRUE(r.volume);
  EXPECT_NEAR(*r.volume, 8.0, 1e-9);
  EXPECT_TRUE(r.coherent);
}

TEST(MeshCheck, ClosedPrimitivesAreCoherent) {
  for (const auto& [name, mesh] : all_primitives()) {
    SCOPED_TRACE(name);
    const auto r = report(mesh);
    EXPECT_EQ(r.degenerate_triangles, 0u);
    EXPECT_EQ(r.self_intersections, 0u);
    if (name == "plane") {
      EXPECT_FALSE(r.closed);
      EXPECT_TRUE(r.oriented);
      EXPECT_EQ(r.boundary_edges, 16u);
      EXPECT_FALSE(r.volume);
      EXPECT_FALSE(r.genus);
      EXPECT_FALSE(r.coherent);
      EXPECT_EQ(r.euler_characteristic, 1);  // a disc
      continue;
    }
    EXPECT_TRUE(r.coherent);
    ASSERT_TRUE(r.volume);
    EXPECT_GT(*r.volume, 0.0);
    EXPECT_EQ(r.euler_characteristic, name == "torus" ? 0 : 2);
    EXPECT_EQ(r.genus, name == "torus" ? 1 : 0);
  }
}

TEST(MeshCheck, SphereVolumeConvergesToAnalytic) {
  const double exact = 4.0 / 3.0 * kPiD * 8.0;  // r = 2
  double previous_error = 1e9;
  for (std::uint32_t n : {8u, 16u, 32u, 64u}) {
    const auto r = report(must(prim::uv_sphere(2.0f, 2 * n, n)));
    ASSERT_TRUE(r.volume);
    const double error = std::fabs(*r.volume - exact) / exact;
    EXPECT_LT(*r.volume, exact) << "an inscribed polyhedron is smaller";
    EXPECT_LT(error, previous_error);
    previous_error = error;
  }
  EXPECT_LT(previous_error, 2e-3);
  const auto ico = report(must(prim::ico_sphere(2.0f, 5)));
  ASSERT_TRUE(ico.volume);
  EXPECT_NEAR(*ico.volume, exact, 1e-3 * exact);
}

TEST(MeshCheck, TorusHasGenusOne) {
  const auto r = report(must(prim::torus(2.0f, 0.5f, 48, 24)));
  EXPECT_EQ(r.euler_characteristic, 0);
  EXPECT_EQ(r.genus, 1);
  ASSERT_TRUE(r.volume);
  EXPECT_NEAR(*r.volume, 2 * kPiD * kPiD * 2.0 * 0.25, 0.02 * 2 * kPiD * kPiD * 2.0 * 0.25);
}

TEST(MeshCheck, OpenBoxLeaks) {
  const auto r = report(open_box());
  EXPECT_EQ(r.boundary_edges, 3u);
  EXPECT_FALSE(r.closed);
  EXPECT_TRUE(r.oriented);
  EXPECT_FALSE(r.volume);
  EXPECT_FALSE(r.genus);
  EXPECT_FALSE(r.coherent);
  EXPECT_EQ(r.euler_characteristic, 1);
}

TEST(MeshCheck, ThreeTrianglesOnOneEdgeAreNonManifold) {
  Mesh m;
  m.vertices = {{0, 0, 0}, {1, 0, 0}, {0, 1, 0}, {0, -1, 0}, {0, 0, 1}};
  m.triangles = {{0, 1, 2}, {1, 0, 3}, {0, 1, 4}};
  const auto r = report(m);
  EXPECT_EQ(r.nonmanifold_edges, 1u);
  EXPECT_EQ(r.edges, 7u);
  EXPECT_EQ(r.boundary_edges, 6u);
  EXPECT_FALSE(r.oriented);
  EXPECT_FALSE(r.coherent);

  // A fin on a closed box: closed, but not manifold, not coherent.
  Mesh fin = must(prim::box({1, 1, 1}));
  fin.vertices.push_back({3, 3, -1});
  fin.triangles.push_back({1, 3, 8});  // on the box edge 1-3
  const auto rf = report(fin);
  EXPECT_EQ(rf.nonmanifold_edges, 1u);
  EXPECT_FALSE(rf.coherent);
}

TEST(MeshCheck, FlippedTriangleIsNotOriented) {
  Mesh m = must(prim::box({1, 1, 1}));
  std::swap(m.triangles[4][1], m.triangles[4][2]);
  const auto r = report(m);
  EXPECT_TRUE(r.closed);
  EXPECT_FALSE(r.oriented);
  EXPECT_EQ(r.misoriented_edges, 3u);
  EXPECT_EQ(r.nonmanifold_edges, 0u);
  EXPECT_FALSE(r.volume);
  EXPECT_FALSE(r.coherent);
}

TEST(MeshCheck, InsideOutBoxHasNegativeVolume) {
  Mesh m = must(prim::box({1, 1, 1}));
  for (auto& t : m.triangles) std::swap(t[1], t[2]);
  const auto r = report(m);
  EXPECT_TRUE(r.oriented);
  ASSERT_TRUE(r.volume);
  EXPECT_NEAR(*r.volume, -8.0, 1e-9);
}

TEST(MeshCheck, OverlappingBoxesSelfIntersect) {
  const Mesh a = must(prim::box({1, 1, 1}));
  const auto r = report(merged(a, translated(a, {1.0f, 0.5f, 0.25f})));
  EXPECT_TRUE(r.closed);
  EXPECT_TRUE(r.oriented);
  EXPECT_GT(r.self_intersections, 0u);
  EXPECT_FALSE(r.coherent);

  const auto apart = report(merged(a, translated(a, {3.0f, 0, 0})));
  EXPECT_EQ(apart.self_intersections, 0u);
  EXPECT_TRUE(apart.coherent);
  EXPECT_EQ(apart.euler_characteristic, 4);
  EXPECT_EQ(apart.genus, 0);  // sum over the two components
  ASSERT_TRUE(apart.volume);
  EXPECT_NEAR(*apart.volume, 16.0, 1e-9);

  const auto touching = report(merged(a, translated(a, {2.0f, 0, 0})));
  EXPECT_GT(touching.self_intersections, 0u) << "face-to-face contact is an intersection";
}

TEST(MeshCheck, VertexPushedThroughTheSphereSelfIntersects) {
  Mesh m = must(prim::uv_sphere(1.0f, 16, 8));
  m.vertices[0] = {0.05f, -1.5f, 0.02f};  // north pole pushed out through the south side
  const auto r = report(m);
  EXPECT_TRUE(r.closed);
  EXPECT_TRUE(r.oriented);
  EXPECT_GT(r.self_intersections, 0u);
  EXPECT_FALSE(r.coherent);
}

TEST(MeshCheck, AdjacentFoldedTrianglesOverlap) {
  Mesh m;
  m.vertices = {{0, 0, 0}, {1, 0, 0}, {0, 1, 0}, {0.5f, 0.5f, 0}, {0.2f, 0.2f, 0}};
  m.triangles = {{0, 1, 2}, {1, 0, 3}};  // share edge 0-1, third vertices on the same side
  EXPECT_EQ(report(m).self_intersections, 1u);
  m.triangles = {{0, 1, 2}, {4, 1, 0}};  // a smaller fold lying inside the first
  EXPECT_EQ(report(m).self_intersections, 1u);
  m.vertices[3] = {0.5f, -0.5f, 0};
  m.triangles = {{0, 1, 2}, {1, 0, 3}};  // opposite sides: a flat, fine fold-out
  EXPECT_EQ(report(m).self_intersections, 0u);
  // Sharing only vertex 0: one pokes through the other.
  m.vertices = {{0, 0, 0}, {2, 0, 0}, {0, 2, 0}, {1, 1, -1}, {0.5f, 0.5f, 1}};
  m.triangles = {{0, 1, 2}, {0, 3, 4}};
  EXPECT_EQ(report(m).self_intersections, 1u);
  m.vertices[4] = {1, 1, -0.5f};
  EXPECT_EQ(report(m).self_intersections, 0u);
}

TEST(MeshCheck, DegenerateAndInvalidInput) {
  Mesh m = must(prim::box({1, 1, 1}));
  m.vertices.push_back({2, 2, 2});
  m.vertices.push_back({3, 3, 3});
  m.vertices.push_back({4, 4, 4});
  m.triangles.push_back({8, 9, 10});  // collinear
  m.triangles.push_back({0, 0, 1});   // repeated index
  const auto r = report(m);
  EXPECT_EQ(r.degenerate_triangles, 2u);
  EXPECT_EQ(r.referenced_vertices, 11u);

  Mesh bad = must(prim::box({1, 1, 1}));
  bad.triangles[1][2] = 8;
  auto e = vw::check_mesh(bad);
  ASSERT_FALSE(e);
  EXPECT_NE(e.error().message.find("triangle 1 uses vertex 8"), std::string::npos);

  Mesh nan = must(prim::box({1, 1, 1}));
  nan.vertices[5].y = std::nanf("");
  auto en = vw::check_mesh(nan);
  ASSERT_FALSE(en);
  EXPECT_NE(en.error().message.find("vertex 5"), std::string::npos);

  const auto empty = report(Mesh{});
  EXPECT_FALSE(empty.closed);
  EXPECT_FALSE(empty.coherent);
}

TEST(MeshCheck, LargeMeshSelfIntersectionIsNotQuadratic) {
  // 100k+ triangles must finish quickly; the timing itself belongs in bench_halfedge.
  const auto r = report(must(prim::ico_sphere(1.0f, 6)));  // 81920 triangles
  EXPECT_EQ(r.triangles, 81920u);
  EXPECT_EQ(r.self_intersections, 0u);
  EXPECT_TRUE(r.coherent);
}

// Independent oracle: non-degenerate triangles meet iff an edge of one meets the other.
bool oracle_segment_triangle(const glm::dvec3& s, const glm::dvec3& t, const glm::dvec3 (&tri)[3]) {
  auto orient = [](const glm::dvec3& a, const glm::dvec3& b, const glm::dvec3& c,
                   const glm::dvec3& d) { return glm::dot(b - a, glm::cross(c - a, d - a)); };
  const double ds = orient(tri[0], tri[1], tri[2], s), dt = orient(tri[0], tri[1], tri[2], t);
  if (ds * dt > 0) return false;
  if (ds == 0 && dt == 0) {
    // Coplanar: in 2D, an endpoint inside, or the segment crossing an edge (closed).
    const glm::dvec3 n = glm::abs(glm::cross(tri[1] - tri[0], tri[2] - tri[0]));
    const int drop = n.x >= n.y && n.x >= n.z ? 0 : (n.y >= n.z ? 1 : 2);
    auto flat = [drop](const glm::dvec3& p) {
      return drop == 0   ? glm::dvec2(p.y, p.z)
             : drop == 1 ? glm::dvec2(p.x, p.z)
                         : glm::dvec2(p.x, p.y);
    };
    auto cross2 = [](glm::dvec2 o, glm::dvec2 a, glm::dvec2 b) {
      return (a.x - o.x) * (b.y - o.y) - (a.y - o.y) * (b.x - o.x);
    };
    const glm::dvec2 t2[3] = {flat(tri[0]), flat(tri[1]), flat(tri[2])};
    auto inside = [&](glm::dvec2 p) {
      const double a = cross2(t2[0], t2[1], p), b = cross2(t2[1], t2[2], p),
                   c = cross2(t2[2], t2[0], p);
      return (a >= 0 && b >= 0 && c >= 0) || (a <= 0 && b <= 0 && c <= 0);
    };
    auto between = [](glm::dvec2 a, glm::dvec2 b, glm::dvec2 p) {
      return std::min(a.x, b.x) <= p.x && p.x <= std::max(a.x, b.x) && std::min(a.y, b.y) <= p.y &&
             p.y <= std::max(a.y, b.y);
    };
    auto meet = [&](glm::dvec2 a, glm::dvec2 b, glm::dvec2 c, glm::dvec2 d) {
      const double d1 = cross2(a, b, c), d2 = cross2(a, b, d), d3 = cross2(c, d, a),
                   d4 = cross2(c, d, b);
      if (d1 * d2 < 0 && d3 * d4 < 0) return true;
      return (d1 == 0 && between(a, b, c)) || (d2 == 0 && between(a, b, d)) ||
             (d3 == 0 && between(c, d, a)) || (d4 == 0 && between(c, d, b));
    };
    const glm::dvec2 s2 = flat(s), e2 = flat(t);
    if (inside(s2) || inside(e2)) return true;
    for (int i = 0; i < 3; ++i) {
      if (meet(s2, e2, t2[i], t2[(i + 1) % 3])) return true;
    }
    return false;
  }
  // The crossing point, then containment by the signs of sub-areas.
  const glm::dvec3 p = s + (t - s) * (ds / (ds - dt));
  const glm::dvec3 n = glm::cross(tri[1] - tri[0], tri[2] - tri[0]);
  const double scale = 1e-9 * glm::dot(n, n);
  const double a = glm::dot(glm::cross(tri[1] - tri[0], p - tri[0]), n);
  const double b = glm::dot(glm::cross(tri[2] - tri[1], p - tri[1]), n);
  const double c = glm::dot(glm::cross(tri[0] - tri[2], p - tri[2]), n);
  return a >= -scale && b >= -scale && c >= -scale;
}

TEST(MeshCheck, TriangleTestAgreesWithEdgeOracle) {
  std::mt19937 rng(7);
  std::uniform_int_distribution<int> coord(-3, 3);  // small integers: many touching cases
  int hits = 0, coplanar = 0, checked = 0;
  for (int trial = 0; trial < 100000; ++trial) {
    glm::dvec3 a[3], b[3];
    for (auto& p : a) p = {coord(rng), coord(rng), coord(rng)};
    for (auto& p : b) p = {coord(rng), coord(rng), trial % 4 == 0 ? 0 : coord(rng)};
    if (trial % 4 == 0) {
      for (auto& p : a) p.z = 0;
    }
    if (glm::length(glm::cross(a[1] - a[0], a[2] - a[0])) == 0) continue;
    if (glm::length(glm::cross(b[1] - b[0], b[2] - b[0])) == 0) continue;
    bool expected = false;
    for (int i = 0; i < 3; ++i) {
      expected = expected || oracle_segment_triangle(a[i], a[(i + 1) % 3], b) ||
                 oracle_segment_triangle(b[i], b[(i + 1) % 3], a);
    }
    const bool got = vw::triangles_intersect(Vec3(a[0]), Vec3(a[1]), Vec3(a[2]), Vec3(b[0]),
                                             Vec3(b[1]), Vec3(b[2]));
    const bool swapped = vw::triangles_intersect(Vec3(b[0]), Vec3(b[1]), Vec3(b[2]), Vec3(a[0]),
                                                 Vec3(a[1]), Vec3(a[2]));
    ASSERT_EQ(got, expected) << "trial " << trial;
    ASSERT_EQ(swapped, expected) << "trial " << trial << " (swapped)";
    hits += expected ? 1 : 0;
    coplanar += trial % 4 == 0 ? 1 : 0;
    ++checked;
  }
  EXPECT_GT(hits, checked / 10);
  EXPECT_GT(checked - hits, checked / 10);
  EXPECT_GT(coplanar, 1000);
}

// ---------------------------------------------------------------------------------------------
// Inside vs outside

TEST(PointInside, Box) {
  const Mesh m = must(prim::box({1.0f, 2.0f, 0.5f}));
  EXPECT_EQ(vw::point_inside(m, {0, 0, 0}), true);
  EXPECT_EQ(vw::point_inside(m, {0.99f, 1.99f, 0.49f}), true);
  EXPECT_EQ(vw::point_inside(m, {1.01f, 0, 0}), false);
  EXPECT_EQ(vw::point_inside(m, {0, 0, -0.51f}), false);
  EXPECT_EQ(vw::point_inside(m, {50, -30, 7}), false);
  EXPECT_EQ(vw::point_inside(m, {1.0f, 0.3f, 0.1f}), std::nullopt) << "on the surface";
  std::mt19937 rng(3);
  std::uniform_real_distribution<float> u(-3, 3);
  for (int i = 0; i < 1000; ++i) {
    const Vec3 p(u(rng), u(rng), u(rng));
    const bool in = std::fabs(p.x) < 1 && std::fabs(p.y) < 2 && std::fabs(p.z) < 0.5f;
    EXPECT_EQ(vw::point_inside(m, p), in) << p.x << " " << p.y << " " << p.z;
  }
}

TEST(PointInside, TorusHoleIsOutside) {
  const Mesh m = must(prim::torus(2.0f, 0.5f, 48, 24));
  EXPECT_EQ(vw::point_inside(m, {0, 0, 0}), false) << "the hole of the doughnut";
  EXPECT_EQ(vw::point_inside(m, {2, 0, 0}), true) << "the middle of the tube";
  EXPECT_EQ(vw::point_inside(m, {0, 0.1f, -2.2f}), true);
  EXPECT_EQ(vw::point_inside(m, {0, 0.6f, -2.0f}), false);
}

TEST(PointInside, PennyInsideTheSphere) {
  const Mesh m = must(prim::ico_sphere(1.0f, 3));
  EXPECT_EQ(vw::point_inside(m, {0.3f, -0.2f, 0.5f}), true);
  EXPECT_EQ(vw::point_inside(m, {0.0f, 0.0f, 0.98f}), true);
  EXPECT_EQ(vw::point_inside(m, {0.0f, 0.0f, 1.01f}), false);
  EXPECT_EQ(vw::point_inside(Mesh{}, {0, 0, 0}), std::nullopt);
}

// ---------------------------------------------------------------------------------------------
// Mass properties

void expect_mat_near(const vw::Mat3& a, const vw::Mat3& b, float tol) {
  for (int c = 0; c < 3; ++c) {
    for (int r = 0; r < 3; ++r) EXPECT_NEAR(a[c][r], b[c][r], tol) << "row " << r << " col " << c;
  }
}

vw::Mat3 box_inertia(float mass, Vec3 half) {
  // m/12 (b^2 + c^2) with full side lengths b = 2 half.y, c = 2 half.z, and so on.
  const Vec3 s = 2.0f * half;
  return vw::Mat3(mass / 12 * (s.y * s.y + s.z * s.z), 0, 0, 0, mass / 12 * (s.x * s.x + s.z * s.z),
                  0, 0, 0, mass / 12 * (s.x * s.x + s.y * s.y));
}

TEST(Mass, BoxMatchesAnalyticInertia) {
  const Vec3 half(1.0f, 2.0f, 0.5f);
  auto mp = vw::mass_properties(must(prim::box(half)), 3.0f);
  ASSERT_TRUE(mp) << mp.error().message;
  EXPECT_NEAR(mp->volume, 8.0f, 1e-5f);
  EXPECT_NEAR(mp->mass, 24.0f, 1e-4f);
  EXPECT_NEAR(glm::length(mp->center_of_mass), 0.0f, 1e-6f);
  expect_mat_near(mp->inertia, box_inertia(24.0f, half), 1e-4f);
}

TEST(Mass, TranslatedBoxMovesCentreNotInertia) {
  const Vec3 half(1.0f, 2.0f, 0.5f), d(100.0f, -40.0f, 7.5f);
  auto mp = vw::mass_properties(translated(must(prim::box(half)), d), 1.0f);
  ASSERT_TRUE(mp);
  EXPECT_NEAR(mp->center_of_mass.x, d.x, 1e-4f);
  EXPECT_NEAR(mp->center_of_mass.y, d.y, 1e-4f);
  EXPECT_NEAR(mp->center_of_mass.z, d.z, 1e-4f);
  expect_mat_near(mp->inertia, box_inertia(8.0f, half), 1e-4f);
}

TEST(Mass, RotatedBoxInertiaIsRotated) {
  const Vec3 half(1.0f, 2.0f, 0.5f);
  const float c = std::cos(0.6f), s = std::sin(0.6f);
  const vw::Mat3 r(c, s, 0, -s, c, 0, 0, 0, 1);  // about z, GLM columns
  Mesh m = must(prim::box(half));
  for (auto& v : m.vertices) v = r * v;
  auto mp = vw::mass_properties(m, 1.0f);
  ASSERT_TRUE(mp);
  const vw::Mat3 expected = r * box_inertia(8.0f, half) * glm::transpose(r);
  EXPECT_GT(std::fabs(expected[0][1]), 0.5f) << "the test needs off-diagonal terms";
  expect_mat_near(mp->inertia, expected, 1e-4f);
}

TEST(Mass, SphereInertiaIsTwoFifthsMr2) {
  auto mp = vw::mass_properties(must(prim::ico_sphere(1.5f, 5)), 2.0f);
  ASSERT_TRUE(mp);
  const double exact_mass = 2.0 * 4.0 / 3.0 * kPiD * 1.5 * 1.5 * 1.5;
  EXPECT_NEAR(mp->mass, exact_mass, 2e-3 * exact_mass);
  const float i = 0.4f * mp->mass * 1.5f * 1.5f;
  for (int a = 0; a < 3; ++a) EXPECT_NEAR(mp->inertia[a][a], i, 3e-3f * i);
  EXPECT_NEAR(mp->inertia[0][1], 0.0f, 1e-3f * i);
}

TEST(Mass, RejectsOpenFlippedAndInsideOut) {
  auto open = vw::mass_properties(open_box());
  ASSERT_FALSE(open);
  EXPECT_NE(open.error().message.find("not closed"), std::string::npos);
  Mesh flipped = must(prim::box({1, 1, 1}));
  std::swap(flipped.triangles[0][1], flipped.triangles[0][2]);
  auto f = vw::mass_properties(flipped);
  ASSERT_FALSE(f);
  EXPECT_NE(f.error().message.find("oriented"), std::string::npos);
  Mesh inside_out = must(prim::box({1, 1, 1}));
  for (auto& t : inside_out.triangles) std::swap(t[1], t[2]);
  auto io = vw::mass_properties(inside_out);
  ASSERT_FALSE(io);
  EXPECT_NE(io.error().message.find("volume"), std::string::npos);
  EXPECT_FALSE(vw::mass_properties(must(prim::box({1, 1, 1})), 0.0f));
}

// ---------------------------------------------------------------------------------------------
// Primitives

TEST(Primitives, HaveNoDuplicateVertices) {
  for (const auto& [name, mesh] : all_primitives()) {
    std::set<std::tuple<float, float, float>> seen;
    for (const Vec3& v : mesh.vertices) seen.insert({v.x, v.y, v.z});
    EXPECT_EQ(seen.size(), mesh.vertices.size()) << name;
  }
}

TEST(Primitives, CapsuleAndCylinderVolumes) {
  const auto cyl = report(must(prim::cylinder(0.5f, 1.0f, 256)));
  ASSERT_TRUE(cyl.volume);
  EXPECT_NEAR(*cyl.volume, kPiD * 0.25 * 2.0, 1e-3);
  const auto cap = report(must(prim::capsule(0.5f, 1.0f, 256, 64)));
  ASSERT_TRUE(cap.volume);
  EXPECT_NEAR(*cap.volume, kPiD * 0.25 * 2.0 + 4.0 / 3.0 * kPiD * 0.125, 2e-3);
}

TEST(Primitives, PlaneFacesUp) {
  const Mesh m = must(prim::plane(1, 1, 2));
  for (const Triangle& t : m.triangles) {
    const Vec3 n =
        glm::cross(m.vertices[t[1]] - m.vertices[t[0]], m.vertices[t[2]] - m.vertices[t[0]]);
    EXPECT_GT(n.y, 0.0f);
  }
}

TEST(Primitives, BadParametersNameTheParameter) {
  auto expect_error = [](const vw::Result<Mesh>& r, const std::string& word) {
    ASSERT_FALSE(r);
    EXPECT_NE(r.error().message.find(word), std::string::npos) << r.error().message;
  };
  expect_error(prim::box({1, -1, 1}), "half_extents.y");
  expect_error(prim::uv_sphere(0, 8, 8), "radius");
  expect_error(prim::uv_sphere(1, 2, 8), "segments");
  expect_error(prim::uv_sphere(1, 8, 1), "rings");
  expect_error(prim::ico_sphere(std::nanf(""), 1), "radius");
  expect_error(prim::ico_sphere(1, 11), "subdivisions");
  expect_error(prim::cylinder(1, 0, 8), "half_height");
  expect_error(prim::capsule(1, 1, 8, 0), "rings");
  expect_error(prim::torus(1, 2, 8, 8), "minor_radius");
  expect_error(prim::torus(2, 1, 8, 2), "minor_segments");
  expect_error(prim::plane(1, 1, 0), "subdivisions");
  expect_error(prim::plane(1, -2, 1), "half_z");
}

}  // namespace
