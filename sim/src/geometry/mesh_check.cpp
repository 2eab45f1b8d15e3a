#include "vw/geometry/mesh_check.hpp"

#include <algorithm>
#include <cmath>
#include <numeric>
#include <string>
#include <vector>

#include <glm/geometric.hpp>
#include <glm/vec2.hpp>
#include <glm/vec3.hpp>

#include "vw/geometry/halfedge.hpp"

namespace vw {

namespace {

using D2 = glm::dvec2;
using D3 = glm::dvec3;

// Largest triangle count whose face and boundary half-edges (at most 6 per triangle) stay below
// the half-edge structure's tag bit.
constexpr std::size_t kMaxTriangles = (std::size_t{1} << 31) / 6 - 1;

D3 d3(const Vec3& v) {
  return D3(v);
}

// Sign of the volume of the tetrahedron (a, b, c, d), the predicate of Guigue-Devillers.
double orient3d(const D3& a, const D3& b, const D3& c, const D3& d) {
  return glm::dot(a - d, glm::cross(b - d, c - d));
}

double orient2d(const D2& a, const D2& b, const D2& c) {
  return (a.x - c.x) * (b.y - c.y) - (a.y - c.y) * (b.x - c.x);
}

// Drops the axis along which the normal is largest, so the projection keeps the most area.
int drop_axis(const D3& n) {
  const D3 a = glm::abs(n);
  if (a.x >= a.y && a.x >= a.z) return 0;
  return a.y >= a.z ? 1 : 2;
}

D2 project(const D3& p, int axis) {
  if (axis == 0) return {p.y, p.z};
  if (axis == 1) return {p.z, p.x};
  return {p.x, p.y};
}

bool on_segment_2d(const D2& a, const D2& b, const D2& p) {
  return std::min(a.x, b.x) <= p.x && p.x <= std::max(a.x, b.x) && std::min(a.y, b.y) <= p.y &&
         p.y <= std::max(a.y, b.y);
}

// Closed segments [a, b] and [c, d] meet.
bool segments_intersect_2d(const D2& a, const D2& b, const D2& c, const D2& d) {
  const double d1 = orient2d(a, b, c), d2 = orient2d(a, b, d);
  const double d3v = orient2d(c, d, a), d4 = orient2d(c, d, b);
  if (((d1 > 0 && d2 < 0) || (d1 < 0 && d2 > 0)) && ((d3v > 0 && d4 < 0) || (d3v < 0 && d4 > 0))) {
    return true;
  }
  return (d1 == 0 && on_segment_2d(a, b, c)) || (d2 == 0 && on_segment_2d(a, b, d)) ||
         (d3v == 0 && on_segment_2d(c, d, a)) || (d4 == 0 && on_segment_2d(c, d, b));
}

// p in the closed, non-degenerate triangle t.
bool point_in_triangle_2d(const D2& p, const D2 (&t)[3]) {
  const double a = orient2d(t[0], t[1], p), b = orient2d(t[1], t[2], p),
               c = orient2d(t[2], t[0], p);
  return (a >= 0 && b >= 0 && c >= 0) || (a <= 0 && b <= 0 && c <= 0);
}

bool triangles_overlap_2d(const D2 (&a)[3], const D2 (&b)[3]) {
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) {
      if (segments_intersect_2d(a[i], a[(i + 1) % 3], b[j], b[(j + 1) % 3])) return true;
    }
  }
  return point_in_triangle_2d(a[0], b) || point_in_triangle_2d(b[0], a);
}

bool coplanar_triangles(const D3& p1, const D3& q1, const D3& r1, const D3& p2, const D3& q2,
                        const D3& r2, const D3& n1) {
  const int axis = drop_axis(n1);
  const D2 a[3] = {project(p1, axis), project(q1, axis), project(r1, axis)};
  const D2 b[3] = {project(p2, axis), project(q2, axis), project(r2, axis)};
  return triangles_overlap_2d(a, b);
}

// Guigue-Devillers, final step: p1 is alone on its side of plane 2 and p2 alone on its side of
// plane 1 (with T2 ordered so p1 sees it counter-clockwise); the intervals on the line of the two
// planes overlap iff neither of these two orientations is positive.
bool check_min_max(const D3& p1, const D3& q1, const D3& r1, const D3& p2, const D3& q2,
                   const D3& r2) {
  if (glm::dot(q2 - q1, glm::cross(p2 - q1, p1 - q1)) > 0) return false;
  if (glm::dot(r2 - p1, glm::cross(p2 - p1, r1 - p1)) > 0) return false;
  return true;
}

// Guigue-Devillers: rotate T2 so p2 is alone on its side of plane 1, flipping T1 to match.
bool tri_tri_3d(const D3& p1, const D3& q1, const D3& r1, const D3& p2, const D3& q2, const D3& r2,
                double dp2, double dq2, double dr2, const D3& n1) {
  if (dp2 > 0) {
    if (dq2 > 0) return check_min_max(p1, r1, q1, r2, p2, q2);
    if (dr2 > 0) return check_min_max(p1, r1, q1, q2, r2, p2);
    return check_min_max(p1, q1, r1, p2, q2, r2);
  }
  if (dp2 < 0) {
    if (dq2 < 0) return check_min_max(p1, q1, r1, r2, p2, q2);
    if (dr2 < 0) return check_min_max(p1, q1, r1, q2, r2, p2);
    return check_min_max(p1, r1, q1, p2, q2, r2);
  }
  if (dq2 < 0) {
    if (dr2 >= 0) return check_min_max(p1, r1, q1, q2, r2, p2);
    return check_min_max(p1, q1, r1, p2, q2, r2);
  }
  if (dq2 > 0) {
    if (dr2 > 0) return check_min_max(p1, r1, q1, p2, q2, r2);
    return check_min_max(p1, q1, r1, q2, r2, p2);
  }
  if (dr2 > 0) return check_min_max(p1, q1, r1, r2, p2, q2);
  if (dr2 < 0) return check_min_max(p1, r1, q1, r2, p2, q2);
  return coplanar_triangles(p1, q1, r1, p2, q2, r2, n1);
}

bool tri_tri(const D3& p1, const D3& q1, const D3& r1, const D3& p2, const D3& q2, const D3& r2) {
  // Signs of T1's vertices against plane 2: all on one side means no intersection.
  const D3 n2 = glm::cross(p2 - r2, q2 - r2);
  const double dp1 = glm::dot(p1 - r2, n2), dq1 = glm::dot(q1 - r2, n2),
               dr1 = glm::dot(r1 - r2, n2);
  if (dp1 * dq1 > 0 && dp1 * dr1 > 0) return false;
  const D3 n1 = glm::cross(q1 - p1, r1 - p1);
  const double dp2 = glm::dot(p2 - r1, n1), dq2 = glm::dot(q2 - r1, n1),
               dr2 = glm::dot(r2 - r1, n1);
  if (dp2 * dq2 > 0 && dp2 * dr2 > 0) return false;

  // Rotate T1 so p1 is alone on its side of plane 2, flipping T2 when p1 is on the positive side.
  if (dp1 > 0) {
    if (dq1 > 0) return tri_tri_3d(r1, p1, q1, p2, r2, q2, dp2, dr2, dq2, n1);
    if (dr1 > 0) return tri_tri_3d(q1, r1, p1, p2, r2, q2, dp2, dr2, dq2, n1);
    return tri_tri_3d(p1, q1, r1, p2, q2, r2, dp2, dq2, dr2, n1);
  }
  if (dp1 < 0) {
    if (dq1 < 0) return tri_tri_3d(r1, p1, q1, p2, q2, r2, dp2, dq2, dr2, n1);
    if (dr1 < 0) return tri_tri_3d(q1, r1, p1, p2, q2, r2, dp2, dq2, dr2, n1);
    return tri_tri_3d(p1, q1, r1, p2, r2, q2, dp2, dr2, dq2, n1);
  }
  if (dq1 < 0) {
    if (dr1 >= 0) return tri_tri_3d(q1, r1, p1, p2, r2, q2, dp2, dr2, dq2, n1);
    return tri_tri_3d(p1, q1, r1, p2, q2, r2, dp2, dq2, dr2, n1);
  }
  if (dq1 > 0) {
    if (dr1 > 0) return tri_tri_3d(p1, q1, r1, p2, r2, q2, dp2, dr2, dq2, n1);
    return tri_tri_3d(q1, r1, p1, p2, q2, r2, dp2, dq2, dr2, n1);
  }
  if (dr1 > 0) return tri_tri_3d(r1, p1, q1, p2, q2, r2, dp2, dq2, dr2, n1);
  if (dr1 < 0) return tri_tri_3d(r1, p1, q1, p2, r2, q2, dp2, dr2, dq2, n1);
  return coplanar_triangles(p1, q1, r1, p2, q2, r2, n1);
}

// Closed segment [s, t] meets the closed, non-degenerate triangle (a, b, c).
bool segment_meets_triangle(const D3& s, const D3& t, const D3& a, const D3& b, const D3& c) {
  const double ds = orient3d(a, b, c, s), dt = orient3d(a, b, c, t);
  if ((ds > 0 && dt > 0) || (ds < 0 && dt < 0)) return false;
  if (ds == 0 && dt == 0) {
    const int axis = drop_axis(glm::cross(b - a, c - a));
    const D2 tri[3] = {project(a, axis), project(b, axis), project(c, axis)};
    const D2 s2 = project(s, axis), t2 = project(t, axis);
    if (point_in_triangle_2d(s2, tri) || point_in_triangle_2d(t2, tri)) return true;
    for (int i = 0; i < 3; ++i) {
      if (segments_intersect_2d(s2, t2, tri[i], tri[(i + 1) % 3])) return true;
    }
    return false;
  }
  const double o1 = orient3d(s, t, a, b), o2 = orient3d(s, t, b, c), o3 = orient3d(s, t, c, a);
  return (o1 >= 0 && o2 >= 0 && o3 >= 0) || (o1 <= 0 && o2 <= 0 && o3 <= 0);
}

// Two triangles of the mesh intersect beyond what their shared vertices imply.
bool faces_intersect(const Mesh& mesh, const Triangle& ta, const Triangle& tb) {
  int shared = 0;
  int ia = -1, ib = -1;  // a shared corner in each, when exactly one is shared
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) {
      if (ta[i] == tb[j]) {
        ++shared;
        ia = i;
        ib = j;
      }
    }
  }
  auto pa = [&](int i) { return d3(mesh.vertices[ta[(i + 3) % 3]]); };
  auto pb = [&](int j) { return d3(mesh.vertices[tb[(j + 3) % 3]]); };
  if (shared == 0) return tri_tri(pa(0), pa(1), pa(2), pb(0), pb(1), pb(2));
  if (shared == 1) {
    // The intersection is convex and contains the shared vertex V; it holds more than V iff
    // the edge opposite V in one triangle meets the other triangle.
    return segment_meets_triangle(pa(ia + 1), pa(ia + 2), pb(0), pb(1), pb(2)) ||
           segment_meets_triangle(pb(ib + 1), pb(ib + 2), pa(0), pa(1), pa(2));
  }
  if (shared == 2) {
    // Sharing edge AB, they overlap only if coplanar with the third vertices on the same side.
    int ca = 0, cb = 0;  // the unshared corners
    for (int i = 0; i < 3; ++i) {
      if (ta[i] != tb[0] && ta[i] != tb[1] && ta[i] != tb[2]) ca = i;
      if (tb[i] != ta[0] && tb[i] != ta[1] && tb[i] != ta[2]) cb = i;
    }
    const D3 a = pa(ca + 1), b = pa(ca + 2), c = pa(ca), d = pb(cb);
    if (orient3d(a, b, c, d) != 0) return false;
    const int axis = drop_axis(glm::cross(b - a, c - a));
    const D2 a2 = project(a, axis), b2 = project(b, axis);
    const double sc = orient2d(a2, b2, project(c, axis)), sd = orient2d(a2, b2, project(d, axis));
    return (sc > 0 && sd > 0) || (sc < 0 && sd < 0);
  }
  return true;  // the same three vertices: the triangles coincide
}

struct Aabb {
  Vec3 lo, hi;
};

bool overlaps(const Aabb& a, const Aabb& b) {
  return a.lo.x <= b.hi.x && b.lo.x <= a.hi.x && a.lo.y <= b.hi.y && b.lo.y <= a.hi.y &&
         a.lo.z <= b.hi.z && b.lo.z <= a.hi.z;
}

// Broad phase: a median-split AABB tree over triangle boxes, traversed against itself.
class AabbTree {
 public:
  explicit AabbTree(const std::vector<Aabb>& boxes, std::vector<std::uint32_t> items)
      : boxes_(boxes), items_(std::move(items)) {
    centres_.resize(boxes_.size());
    for (std::uint32_t i : items_) centres_[i] = boxes_[i].lo + boxes_[i].hi;
    if (!items_.empty()) {
      nodes_.reserve(2 * items_.size());
      nodes_.push_back({});
      build(0, 0, static_cast<std::uint32_t>(items_.size()));
    }
  }

  // Every pair of distinct items whose boxes overlap, once: the tree collided with itself.
  template <class Visit>
  void self_pairs(Visit visit) const {
    if (nodes_.empty()) return;
    std::vector<std::pair<std::uint32_t, std::uint32_t>> stack{{0, 0}};
    while (!stack.empty()) {
      const auto [a, b] = stack.back();
      stack.pop_back();
      const Node &na = nodes_[a], &nb = nodes_[b];
      if (a == b) {
        if (na.count > 0) {
          for (std::uint32_t i = na.first; i < na.first + na.count; ++i) {
            for (std::uint32_t j = i + 1; j < na.first + na.count; ++j) test(i, j, visit);
          }
        } else {
          stack.push_back({na.first, na.first});
          stack.push_back({na.first + 1, na.first + 1});
          stack.push_back({na.first, na.first + 1});
        }
        continue;
      }
      if (!overlaps(na.box, nb.box)) continue;
      if (na.count > 0 && nb.count > 0) {
        for (std::uint32_t i = na.first; i < na.first + na.count; ++i) {
          for (std::uint32_t j = nb.first; j < nb.first + nb.count; ++j) test(i, j, visit);
        }
      } else if (nb.count > 0 || (na.count == 0 && size(na) >= size(nb))) {
        stack.push_back({na.first, b});  // descend the larger inner node
        stack.push_back({na.first + 1, b});
      } else {
        stack.push_back({a, nb.first});
        stack.push_back({a, nb.first + 1});
      }
    }
  }

 private:
  static constexpr std::uint32_t kLeafSize = 4;
  struct Node {
    Aabb box;
    std::uint32_t first = 0;  // leaf: first item; inner: left child (right is first + 1)
    std::uint32_t count = 0;  // items in a leaf, 0 for an inner node
  };

  void build(std::uint32_t node, std::uint32_t begin, std::uint32_t end) {
    Aabb box = boxes_[items_[begin]];
    Aabb centres{centres_[items_[begin]], centres_[items_[begin]]};
    for (std::uint32_t i = begin; i < end; ++i) {
      const Aabb& b = boxes_[items_[i]];
      box.lo = glm::min(box.lo, b.lo);
      box.hi = glm::max(box.hi, b.hi);
      centres.lo = glm::min(centres.lo, centres_[items_[i]]);
      centres.hi = glm::max(centres.hi, centres_[items_[i]]);
    }
    nodes_[node].box = box;
    if (end - begin <= kLeafSize) {
      nodes_[node].first = begin;
      nodes_[node].count = end - begin;
      return;
    }
    const Vec3 extent = centres.hi - centres.lo;
    const int axis =
        extent.x >= extent.y && extent.x >= extent.z ? 0 : (extent.y >= extent.z ? 1 : 2);
    const std::uint32_t mid = begin + (end - begin) / 2;
    std::nth_element(
        items_.begin() + begin, items_.begin() + mid, items_.begin() + end,
        [&](std::uint32_t a, std::uint32_t b) { return centres_[a][axis] < centres_[b][axis]; });
    const auto left = static_cast<std::uint32_t>(nodes_.size());
    nodes_[node].first = left;
    nodes_[node].count = 0;
    nodes_.push_back({});
    nodes_.push_back({});
    build(left, begin, mid);
    build(left + 1, mid, end);
  }

  static float size(const Node& n) {
    const Vec3 e = n.box.hi - n.box.lo;
    return e.x + e.y + e.z;
  }
  template <class Visit>
  void test(std::uint32_t i, std::uint32_t j, Visit& visit) const {
    if (overlaps(boxes_[items_[i]], boxes_[items_[j]])) visit(items_[i], items_[j]);
  }

  const std::vector<Aabb>& boxes_;
  std::vector<Vec3> centres_;  // twice the box centre, the split key
  std::vector<std::uint32_t> items_;
  std::vector<Node> nodes_;
};

bool zero_area(const Mesh& mesh, const Triangle& t) {
  const D3 a = d3(mesh.vertices[t[0]]);
  const D3 n = glm::cross(d3(mesh.vertices[t[1]]) - a, d3(mesh.vertices[t[2]]) - a);
  return n.x == 0 && n.y == 0 && n.z == 0;
}

std::uint64_t count_self_intersections(const Mesh& mesh, const std::vector<std::uint8_t>& skip) {
  const std::size_t nf = mesh.triangles.size();
  std::vector<Aabb> boxes(nf);
  std::vector<std::uint32_t> items;
  items.reserve(nf);
  for (std::size_t f = 0; f < nf; ++f) {
    const Triangle& t = mesh.triangles[f];
    const Vec3 &a = mesh.vertices[t[0]], &b = mesh.vertices[t[1]], &c = mesh.vertices[t[2]];
    boxes[f] = {glm::min(a, glm::min(b, c)), glm::max(a, glm::max(b, c))};
    if (!skip[f]) items.push_back(static_cast<std::uint32_t>(f));
  }
  const AabbTree tree(boxes, items);
  std::uint64_t count = 0;
  tree.self_pairs([&](std::uint32_t f, std::uint32_t g) {
    if (faces_intersect(mesh, mesh.triangles[f], mesh.triangles[g])) ++count;
  });
  return count;
}

// Genus per edge-connected component, summed; nullopt if some component is not a closed surface.
std::optional<std::int64_t> total_genus(const HalfEdgeMesh& he) {
  const std::uint32_t nf = he.face_count();
  std::vector<std::uint32_t> parent(nf);
  std::iota(parent.begin(), parent.end(), 0u);
  auto find = [&](std::uint32_t x) {
    while (parent[x] != x) x = parent[x] = parent[parent[x]];
    return x;
  };
  for (std::uint32_t h = 0; h < 3 * nf; ++h) {
    const std::uint32_t t = he.twin(h);
    if (t != kInvalidIndex && !he.is_boundary(t)) {
      const std::uint32_t a = find(h / 3), b = find(t / 3);
      if (a != b) parent[std::max(a, b)] = std::min(a, b);
    }
  }
  // Closed and oriented: every edge has two faces of one component, so E_i = 3 F_i / 2.
  std::vector<std::int64_t> faces(nf, 0), chi(nf, 0);  // indexed by component root
  for (std::uint32_t f = 0; f < nf; ++f) ++faces[find(f)];
  for (std::uint32_t r = 0; r < nf; ++r) {
    if (faces[r] % 2 != 0) return std::nullopt;
    chi[r] = faces[r] - 3 * faces[r] / 2;
  }
  // Each manifold vertex lies in exactly one component: that of any of its faces.
  for (std::uint32_t v = 0; v < he.vertex_count(); ++v) {
    auto corners = he.vertex_corners(v);
    if (!corners.empty()) ++chi[find(corners[0] / 3)];
  }
  std::int64_t genus = 0;
  for (std::uint32_t r = 0; r < nf; ++r) {
    if (faces[r] == 0 || find(r) != r) continue;
    const std::int64_t twice = 2 - chi[r];
    if (twice < 0 || twice % 2 != 0) return std::nullopt;
    genus += twice / 2;
  }
  return genus;
}

}  // namespace

float origin_radius(const Mesh& mesh) {
  float r2 = 0;
  for (const Vec3& v : mesh.vertices) r2 = std::max(r2, glm::dot(v, v));
  return std::sqrt(r2);
}

Result<void> validate_mesh(const Mesh& mesh) {
  if (mesh.triangles.size() > kMaxTriangles) {
    return fail("mesh has " + std::to_string(mesh.triangles.size()) + " triangles; at most " +
                std::to_string(kMaxTriangles) + " are supported");
  }
  if (mesh.vertices.size() >= kInvalidIndex) {
    return fail("mesh has " + std::to_string(mesh.vertices.size()) +
                " vertices; at most 4294967294 are supported");
  }
  for (std::size_t i = 0; i < mesh.vertices.size(); ++i) {
    const Vec3& v = mesh.vertices[i];
    if (!std::isfinite(v.x) || !std::isfinite(v.y) || !std::isfinite(v.z)) {
      return fail("vertex " + std::to_string(i) + " has a non-finite coordinate (" +
                  std::to_string(v.x) + ", " + std::to_string(v.y) + ", " + std::to_string(v.z) +
                  ")");
    }
  }
  for (std::size_t f = 0; f < mesh.triangles.size(); ++f) {
    for (std::uint32_t index : mesh.triangles[f]) {
      if (index >= mesh.vertices.size()) {
        return fail("triangle " + std::to_string(f) + " uses vertex " + std::to_string(index) +
                    " but the mesh has only " + std::to_string(mesh.vertices.size()) + " vertices");
      }
    }
  }
  return {};
}

bool triangles_intersect(const Vec3& p1, const Vec3& q1, const Vec3& r1, const Vec3& p2,
                         const Vec3& q2, const Vec3& r2) {
  return tri_tri(d3(p1), d3(q1), d3(r1), d3(p2), d3(q2), d3(r2));
}

Result<MeshReport> check_mesh(const Mesh& mesh) {
  auto built = HalfEdgeMesh::build(mesh);
  if (!built) return std::unexpected(built.error());
  const HalfEdgeMesh& he = *built;
  const HalfEdgeStats& s = he.stats();

  MeshReport r;
  r.vertices = static_cast<std::uint32_t>(mesh.vertices.size());
  r.referenced_vertices = s.referenced_vertices;
  r.triangles = static_cast<std::uint32_t>(mesh.triangles.size());
  r.edges = s.edges;
  r.boundary_edges = s.boundary_edges;
  r.nonmanifold_edges = s.nonmanifold_edges;
  r.misoriented_edges = s.misoriented_edges;
  r.nonmanifold_vertices = s.nonmanifold_vertices;
  r.closed = r.triangles > 0 && s.boundary_edges == 0;
  r.oriented = s.nonmanifold_edges == 0 && s.misoriented_edges == 0;
  r.euler_characteristic =
      std::int64_t{r.referenced_vertices} - std::int64_t{r.edges} + std::int64_t{r.triangles};

  std::vector<std::uint8_t> degenerate(mesh.triangles.size(), 0);
  for (std::size_t f = 0; f < mesh.triangles.size(); ++f) {
    const Triangle& t = mesh.triangles[f];
    if (t[0] == t[1] || t[1] == t[2] || t[2] == t[0] || zero_area(mesh, t)) {
      degenerate[f] = 1;
      ++r.degenerate_triangles;
    }
  }
  r.self_intersections = count_self_intersections(mesh, degenerate);

  if (r.closed && r.oriented) {
    // Relative to the box centre, so a model far from the origin keeps its precision.
    D3 lo(mesh.vertices[mesh.triangles[0][0]]), hi = lo;
    for (const Triangle& t : mesh.triangles) {
      for (std::uint32_t i : t) {
        lo = glm::min(lo, d3(mesh.vertices[i]));
        hi = glm::max(hi, d3(mesh.vertices[i]));
      }
    }
    const D3 c = 0.5 * (lo + hi);
    double six_volume = 0;
    for (const Triangle& t : mesh.triangles) {
      const D3 a = d3(mesh.vertices[t[0]]) - c, b = d3(mesh.vertices[t[1]]) - c,
               d = d3(mesh.vertices[t[2]]) - c;
      six_volume += glm::dot(a, glm::cross(b, d));
    }
    r.volume = six_volume / 6.0;
    if (s.nonmanifold_vertices == 0 && s.degenerate_faces == 0) r.genus = total_genus(he);
  }
  r.coherent = r.closed && r.nonmanifold_edges == 0 && r.oriented && r.self_intersections == 0;
  return r;
}

std::optional<bool> point_inside(const Mesh& mesh, Vec3 p) {
  if (mesh.triangles.empty() || !validate_mesh(mesh)) return std::nullopt;
  if (!std::isfinite(p.x) || !std::isfinite(p.y) || !std::isfinite(p.z)) return std::nullopt;
  const D3 q = d3(p);
  double total = 0;  // sum of signed solid angles (Van Oosterom-Strackee)
  for (const Triangle& t : mesh.triangles) {
    const D3 a = d3(mesh.vertices[t[0]]) - q, b = d3(mesh.vertices[t[1]]) - q,
             c = d3(mesh.vertices[t[2]]) - q;
    const double la = glm::length(a), lb = glm::length(b), lc = glm::length(c);
    const double det = glm::dot(a, glm::cross(b, c));
    const double den =
        la * lb * lc + glm::dot(a, b) * lc + glm::dot(b, c) * la + glm::dot(c, a) * lb;
    if (det == 0 && den <= 0) return std::nullopt;  // on this triangle (or one of its edges)
    total += 2.0 * std::atan2(det, den);
  }
  const double winding = total / (4.0 * 3.14159265358979323846);
  const double nearest = std::round(winding);
  if (std::fabs(winding - nearest) > 0.25) return std::nullopt;
  return nearest != 0;
}

}  // namespace vw
