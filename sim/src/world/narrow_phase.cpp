// Narrow phase: contact manifolds from the shapes (sphere, convex, mesh; closest points on
// Embree BVHs), at most four points each, and the waking of sleeping islands that are touched.
#include "step.hpp"

namespace vw::dyn {

namespace {

// The closest of a gathered set of triangles to p, within radius: the answer a full query
// would give (same tie-break), without walking the BVH again for each point.
bool closest_among(const std::vector<ClosestQuery::Candidate>& cands, ClosestQuery& q,
                   float radius) {
  for (const auto& t : cands) {
    if (std::fabs(glm::dot(q.p - t.a, t.n)) > radius) continue;  // its plane is already too far
    const TriangleClosest cp = closest_point_on_triangle(q.p, t.a, t.b, t.c);
    const Vec3 d = q.p - cp.point;
    const float d2 = glm::dot(d, d);
    if (d2 > radius * radius) continue;
    if (q.found && (d2 > q.dist2 || (d2 == q.dist2 && (t.geom > q.geom ||
                                                       (t.geom == q.geom && t.prim >= q.prim))))) {
      continue;
    }
    q.found = true;
    q.dist2 = d2;
    q.point = cp.point;
    q.normal = t.n;
    q.on_face = cp.feature == TriangleFeature::Face;
    q.geom = t.geom;
    q.prim = t.prim;
  }
  return q.found;
}

bool closest_callback(RTCPointQueryFunctionArguments* args) {
  auto* q = static_cast<ClosestQuery*>(args->userPtr);
  Vec3 a, b, c;
  if (q->mesh) {
    const Triangle& t = q->mesh->mesh.triangles[args->primID];
    a = q->mesh->mesh.vertices[t[0]];
    b = q->mesh->mesh.vertices[t[1]];
    c = q->mesh->mesh.vertices[t[2]];
  } else {
    const std::uint32_t slot = q->world->static_geom_to_slot[args->geomID];
    const Slot& s = q->world->slots[slot];
    const Triangle& t = q->world->meshes[s.mesh.slot()].mesh.triangles[args->primID];
    a = s.world_vertices[t[0]];
    b = s.world_vertices[t[1]];
    c = s.world_vertices[t[2]];
  }
  const TriangleClosest cp = closest_point_on_triangle(q->p, a, b, c);
  const Vec3 d = q->p - cp.point;
  const float d2 = glm::dot(d, d);
  if (q->gather) {
    if (d2 > args->query->radius * args->query->radius) return false;
    const Vec3 n = glm::cross(b - a, c - a);
    const float len = glm::length(n);
    if (len >= 1e-12f) q->gather->push_back({args->geomID, args->primID, a, b, c, n / len});
    return false;
  }
  if (q->per_geom) {
    if (d2 > args->query->radius * args->query->radius) return false;
    ClosestQuery* slot = nullptr;
    for (ClosestQuery& g : *q->per_geom) {
      if (g.geom == args->geomID) slot = &g;
    }
    if (!slot) {
      q->per_geom->push_back(ClosestQuery{});
      slot = &q->per_geom->back();
      slot->geom = args->geomID;
    }
    if (slot->found && (d2 > slot->dist2 || (d2 == slot->dist2 && args->primID >= slot->prim))) {
      return false;
    }
    const Vec3 n = glm::cross(b - a, c - a);
    const float len = glm::length(n);
    if (len < 1e-12f) return false;
    slot->found = true;
    slot->dist2 = d2;
    slot->point = cp.point;
    slot->normal = n / len;
    slot->on_face = cp.feature == TriangleFeature::Face;
    slot->prim = args->primID;
    return false;
  }
  // Ties go to the lower (geometry, triangle): the answer must not depend on traversal order.
  if (q->found && (d2 > q->dist2 ||
                   (d2 == q->dist2 && (args->geomID > q->geom ||
                                       (args->geomID == q->geom && args->primID >= q->prim))))) {
    return false;
  }
  const Vec3 n = glm::cross(b - a, c - a);
  const float len = glm::length(n);
  if (len < 1e-12f) return false;
  q->found = true;
  q->dist2 = d2;
  q->point = cp.point;
  q->normal = n / len;
  q->on_face = cp.feature == TriangleFeature::Face;
  q->geom = args->geomID;
  q->prim = args->primID;
  const float r = std::sqrt(d2);
  if (r < args->query->radius) {
    args->query->radius = r;
    return true;
  }
  return false;
}

bool closest_on(RTCScene scene, ClosestQuery& q, float radius) {
  RTCPointQuery pq;
  pq.x = q.p.x;
  pq.y = q.p.y;
  pq.z = q.p.z;
  pq.radius = radius;
  pq.time = 0;
  RTCPointQueryContext ctx;
  rtcInitPointQueryContext(&ctx);
  rtcPointQuery(scene, &pq, &ctx, closest_callback, &q);
  return q.found;
}

// closest_on for a small convex hull (a box's 12 triangles), every triangle tried in turn: the
// answer of the BVH query (same distances, same tie-break to the lower triangle) for anything
// within the radius, without Embree's traversal and callback for a dozen triangles. A point
// farther than the radius (and a millimetre, for the planes' rounding) in front of a face plane
// is farther than that from the whole hull: no triangle is tried.
constexpr std::size_t kFewTriangles = 32;

bool closest_on_hull(const MeshData& m, ClosestQuery& q, float radius) {
  for (const Vec4& plane : m.planes) {
    if (glm::dot(Vec3(plane), q.p) + plane.w > radius + 0.001f) return false;
  }
  const float r2 = radius * radius;
  const auto& tris = m.mesh.triangles;
  const auto& verts = m.mesh.vertices;
  for (std::uint32_t prim = 0; prim < tris.size(); ++prim) {
    const Vec3 a = verts[tris[prim][0]], b = verts[tris[prim][1]], c = verts[tris[prim][2]];
    const TriangleClosest cp = closest_point_on_triangle(q.p, a, b, c);
    const Vec3 d = q.p - cp.point;
    const float d2 = glm::dot(d, d);
    if (d2 > r2 || (q.found && d2 >= q.dist2)) continue;  // ties: the lower triangle, met first
    const Vec3 n = glm::cross(b - a, c - a);
    const float len = glm::length(n);
    if (len < 1e-12f) continue;
    q.found = true;
    q.dist2 = d2;
    q.point = cp.point;
    q.normal = n / len;
    q.on_face = cp.feature == TriangleFeature::Face;
    q.geom = 0;
    q.prim = prim;
  }
  return q.found;
}

// Closest points c1 on segment p1 q1 and c2 on p2 q2 (Ericson, Real-Time Collision Detection,
// 5.1.9).
void closest_between_segments(const Vec3& p1, const Vec3& q1, const Vec3& p2, const Vec3& q2,
                              Vec3& c1, Vec3& c2) {
  constexpr float kEps = 1e-12f;
  const Vec3 d1 = q1 - p1, d2 = q2 - p2, r = p1 - p2;
  const float a = glm::dot(d1, d1), e = glm::dot(d2, d2), f = glm::dot(d2, r);
  float s = 0, t = 0;
  if (a > kEps && e <= kEps) {
    s = std::clamp(-glm::dot(d1, r) / a, 0.0f, 1.0f);
  } else if (a <= kEps && e > kEps) {
    t = std::clamp(f / e, 0.0f, 1.0f);
  } else if (a > kEps) {
    const float b = glm::dot(d1, d2), c = glm::dot(d1, r), denom = a * e - b * b;
    s = denom > 0 ? std::clamp((b * f - c * e) / denom, 0.0f, 1.0f) : 0.0f;
    t = (b * s + f) / e;
    if (t < 0) {
      t = 0;
      s = std::clamp(-c / a, 0.0f, 1.0f);
    } else if (t > 1) {
      t = 1;
      s = std::clamp((b - c) / a, 0.0f, 1.0f);
    }
  }
  c1 = p1 + d1 * s;
  c2 = p2 + d2 * t;
}

// Edge-edge axes: more than this many direction pairs (round hulls) are left to the face axes.
constexpr std::size_t kMaxEdgeAxes = 256;
// An edge axis must beat the best face axis by this much: a face manifold (several points) is
// the stabler answer when the two are about equal (a box landing flat).
constexpr float kEdgeTolerance = 0.1f * kLinearSlop;
// Feature ids of edge contacts, apart from the point indices of vertex contacts.
constexpr std::uint32_t kEdgeFeature = 0x40000000u;

// A convex hull's extent along u (its frame).
void extent(const MeshData& m, const Vec3& u, float& lo, float& hi) {
  lo = 1e30f, hi = -1e30f;
  for (const Vec3& v : m.mesh.vertices) {
    const float d = glm::dot(u, v);
    lo = std::min(lo, d);
    hi = std::max(hi, d);
  }
}

// The hull's edge with direction `dir` that lies farthest along u (its frame).
const std::array<std::uint32_t, 3>* supporting_edge(const MeshData& m, std::uint32_t dir,
                                                    const Vec3& u) {
  const std::array<std::uint32_t, 3>* best = nullptr;
  float most = -1e30f;
  for (const auto& e : m.edges) {
    if (e[2] != dir) continue;
    const float d = glm::dot(u, m.mesh.vertices[e[0]] + m.mesh.vertices[e[1]]);
    if (d > most) most = d, best = &e;
  }
  return best;
}

// The best edge-edge axis so far.
struct EdgeAxis {
  bool found = false;
  float sep = -1e30f;
  Vec3 u{0.0f};  // A's frame, unit, from A to the other
  std::uint32_t dir_a = 0, dir_b = 0;
};

// Separation along u (A's frame) of A's extent [a_lo, a_hi] and the other's [b_lo, b_hi], with
// whichever sign of u separates more (u flipped to match): kept in `best` if it is the greatest.
void try_axis(EdgeAxis& best, Vec3 u, float a_lo, float a_hi, float b_lo, float b_hi,
              std::uint32_t dir_a, std::uint32_t dir_b) {
  float sep = b_lo - a_hi;
  if (a_lo - b_hi > sep) sep = a_lo - b_hi, u = -u;
  if (sep > best.sep) best = {true, sep, u, dir_a, dir_b};
}

// Convex hull A against convex hull B: the edge-edge axis of greatest separation, or the first
// that separates them by more than `limit` (then nothing touches).
EdgeAxis edge_separation(const MeshData& a, const MeshData& b, const Pose& b_in_a, float limit) {
  EdgeAxis best;
  if (a.edge_dirs.size() * b.edge_dirs.size() > kMaxEdgeAxes) return best;
  const Quat to_b = conjugate(b_in_a.q);
  for (std::uint32_t j = 0; j < b.edge_dirs.size(); ++j) {
    const Vec3 db = b_in_a.apply_direction(b.edge_dirs[j]);
    for (std::uint32_t i = 0; i < a.edge_dirs.size(); ++i) {
      Vec3 u = glm::cross(a.edge_dirs[i], db);
      const float len = glm::length(u);
      if (len < 1e-3f) continue;  // parallel edges: a face axis covers them
      u /= len;
      float a_lo, a_hi, b_lo, b_hi;
      extent(a, u, a_lo, a_hi);
      extent(b, rotate(to_b, u), b_lo, b_hi);
      const float off = glm::dot(u, b_in_a.p);
      try_axis(best, u, a_lo, a_hi, b_lo + off, b_hi + off, i, j);
      if (best.sep > limit) return best;
    }
  }
  return best;
}

// The part [t0, t1] of the segment p q (hull frame) over face `face` of a convex hull: inside
// (within a slop) every other plane but the opposite one. False: none of it.
bool clip_to_face(const std::vector<Vec4>& planes, std::size_t face, const Vec3& p, const Vec3& q,
                  float& t0, float& t1) {
  const Vec3 n(planes[face]);
  for (std::size_t k = 0; k < planes.size() && t0 <= t1; ++k) {
    const Vec3 side(planes[k]);
    if (k == face || glm::dot(side, n) < -0.999f) continue;
    const float fp = glm::dot(side, p) + planes[k].w - kLinearSlop;
    const float fq = glm::dot(side, q) + planes[k].w - kLinearSlop;
    if (fp > 0 && fq > 0) return false;
    if (fp > 0) t0 = std::max(t0, fp / (fp - fq));
    if (fq > 0) t1 = std::min(t1, fp / (fp - fq));
  }
  return t0 <= t1;
}

// Points of contact between a convex body (A, pose `pose`) and a segment of the stationary
// geometry (B, world): SAT over the body's face normals and its edges crossed with the segment.
// A face axis gives the part of the segment over that face (up to two points), an edge axis the
// closest points of the two edges (one). Returns how many went into `out`.
int segment_against_convex(const MeshData& m, const Pose& pose, const Vec3& p_world,
                           const Vec3& q_world, float limit, RawPoint out[2]) {
  const Vec3 p = pose.to_local(p_world), q = pose.to_local(q_world), e = q - p;
  std::size_t face = 0;
  float face_sep = -1e30f;
  for (std::size_t k = 0; k < m.planes.size(); ++k) {
    const Vec3 n(m.planes[k]);
    const float s = std::min(glm::dot(n, p), glm::dot(n, q)) + m.planes[k].w;
    if (s > face_sep) face_sep = s, face = k;
  }
  if (face_sep > limit) return 0;
  EdgeAxis edge;
  const float e_len = glm::length(e);
  if (m.edge_dirs.size() <= kMaxEdgeAxes && e_len > 1e-6f) {
    for (std::uint32_t i = 0; i < m.edge_dirs.size(); ++i) {
      Vec3 u = glm::cross(m.edge_dirs[i], e / e_len);
      const float len = glm::length(u);
      if (len < 1e-3f) continue;
      u /= len;
      float lo, hi;
      extent(m, u, lo, hi);
      const float sp = glm::dot(u, p), sq = glm::dot(u, q);
      try_axis(edge, u, lo, hi, std::min(sp, sq), std::max(sp, sq), i, 0);
    }
  }
  if (edge.found && edge.sep > limit) return 0;
  if (edge.found && edge.sep > face_sep + kEdgeTolerance) {
    const auto* be = supporting_edge(m, edge.dir_a, edge.u);
    if (!be) return 0;
    Vec3 on_body, on_seg;
    closest_between_segments(m.mesh.vertices[(*be)[0]], m.mesh.vertices[(*be)[1]], p, q, on_body,
                             on_seg);
    const float s = glm::dot(on_seg - on_body, edge.u);
    if (s > limit) return 0;
    out[0] = {pose.apply(on_body), pose.apply(on_seg), s, 0, pose.apply_direction(edge.u)};
    return 1;
  }
  // The part of the segment over the face.
  const Vec3 n(m.planes[face]);
  float t0 = 0, t1 = 1;
  if (!clip_to_face(m.planes, face, p, q, t0, t1)) return 0;
  int count = 0;
  for (const float t : {t0, t1}) {
    if (count == 1 && t1 - t0 < 1e-4f) break;
    const Vec3 x = p + e * t;
    const float d = glm::dot(n, x) + m.planes[face].w;
    if (d > limit) continue;
    out[count] = {pose.apply(x - d * n), pose.apply(x), d, static_cast<std::uint32_t>(count),
                  pose.apply_direction(n)};
    ++count;
  }
  return count;
}

// The stationary triangles' convex edges near a convex body (a ridge, a step's edge, a
// corner) against the body: its own points only find the faces, so an edge poking into the
// body's face or crossing its edge would be missed. An edge shared by two gathered triangles is
// tested once, and only where they meet at a convex crease (a flat floor's diagonals and inside
// corners are left to the points). Sorted by feature: the gather's order does not matter.
void mesh_edges_against(const World::Impl& w, const std::vector<ClosestQuery::Candidate>& tris,
                        const MeshData& m, const Pose& pose, float limit,
                        std::vector<std::pair<std::uint32_t, RawPoint>>& found) {
  const Vec3 centre = pose.apply(m.com);
  const std::size_t first = found.size();
  for (const auto& t : tris) {
    const Vec3 v[3] = {t.a, t.b, t.c};
    for (std::uint32_t k = 0; k < 3; ++k) {
      const Vec3 p = v[k], q = v[(k + 1) % 3];
      Vec3 near_centre, unused;
      closest_between_segments(p, q, centre, centre, near_centre, unused);
      if (glm::distance(near_centre, centre) > m.radius + limit) continue;
      bool convex = true, mine = true, neighbour = false;
      for (std::size_t i = 0; i < tris.size() && !neighbour; ++i) {
        const auto& o = tris[i];
        if (o.geom != t.geom || o.prim == t.prim) continue;
        const Vec3 ov[3] = {o.a, o.b, o.c};
        for (std::uint32_t j = 0; j < 3 && !neighbour; ++j) {
          if (ov[j] != q || ov[(j + 1) % 3] != p) continue;
          neighbour = true;
          convex = glm::dot(t.n, o.n) < 0.9999f && glm::dot(t.n, ov[(j + 2) % 3] - p) < 0;
          mine = t.prim < o.prim;
        }
      }
      if (!convex || !mine) continue;
      RawPoint pts[2];
      const int n = segment_against_convex(m, pose, p, q, limit, pts);
      for (int i = 0; i < n; ++i) {
        pts[i].feature = kEdgeFeature | (((t.prim * 3 + k) * 2 + pts[i].feature) & 0x3fffffffu);
        found.emplace_back(w.static_geom_to_slot[t.geom], pts[i]);
      }
    }
  }
  std::sort(found.begin() + static_cast<std::ptrdiff_t>(first), found.end(),
            [](const auto& x, const auto& y) {
              return x.first != y.first ? x.first < y.first : x.second.feature < y.second.feature;
            });
}

}  // namespace

// --- shape tests: each appends RawPoints with normals from A to B -------------------------

// A point p of A (world) against B's surface given by a closest-point query.

void Step::point_against(const ClosestQuery& q, const Vec3& p, float limit, std::uint32_t feature,
                         const Pose* b_pose) {
  if (!q.found) return;
  Vec3 qp = q.point, nt = q.normal;
  if (b_pose) {
    qp = b_pose->apply(qp);
    nt = b_pose->apply_direction(nt);
  }
  const float d = std::sqrt(q.dist2);
  const float signed_d = glm::dot(p - qp, nt);
  Vec3 n;
  float s;
  if (q.on_face || d < 1e-6f || signed_d < 0) {
    n = -nt;  // B's outward normal, reversed: from A into B
    s = signed_d;
  } else {
    n = (qp - p) / d;
    s = d;
  }
  if (s > limit) return;
  raw.push_back({p, qp, s, feature, n});
}

void Step::sphere_against_mesh(const MeshData& ma, const Pose& pa, const MeshData& mb,
                               const Pose* pb, float limit, bool swap) {
  const Vec3 c = pa.apply(ma.com);
  ClosestQuery q;
  q.world = &w;
  q.mesh = pb ? &mb : nullptr;
  q.p = pb ? pb->to_local(c) : c;
  if (pb && mb.shape == ShapeKind::Convex && mb.mesh.triangles.size() <= kFewTriangles) {
    closest_on_hull(mb, q, ma.radius + limit);
  } else {
    closest_on(pb ? mb.blas : w.static_scene, q, ma.radius + limit);
  }
  if (!q.found) return;
  const std::size_t before = raw.size();
  point_against(q, c, ma.radius + limit, 0, pb);
  if (raw.size() == before) return;
  RawPoint& r = raw.back();
  r.s -= ma.radius;
  r.pa = c + r.n * ma.radius;
  if (r.s > limit) {
    raw.pop_back();
    return;
  }
  if (swap) {
    std::swap(r.pa, r.pb);
    r.n = -r.n;
  }
}

void Step::sphere_sphere(const MeshData& ma, const Pose& pa, const MeshData& mb, const Pose& pb,
                         float limit) {
  const Vec3 ca = pa.apply(ma.com), cb = pb.apply(mb.com);
  const Vec3 d = cb - ca;
  const float len = glm::length(d);
  const float s = len - ma.radius - mb.radius;
  if (s > limit) return;
  const Vec3 n = len > 1e-9f ? d / len : Vec3(0, 1, 0);
  raw.push_back({ca + n * ma.radius, cb - n * mb.radius, s, 0, n});
}

// Points of A against a non-convex (or any) B through closest points on B's BVH.

void Step::points_against_mesh(const MeshData& ma, const Pose& pa, const MeshData& mb,
                               const Pose* pb, float limit, std::uint32_t side, bool swap) {
  for (std::uint32_t i = 0; i < ma.points.size(); ++i) {
    const Vec3 p = pa.apply(ma.points[i]);
    ClosestQuery q;
    q.world = &w;
    q.mesh = pb ? &mb : nullptr;
    q.p = pb ? pb->to_local(p) : p;
    if (!closest_on(pb ? mb.blas : w.static_scene, q, limit + kLinearSlop)) continue;
    const std::size_t before = raw.size();
    point_against(q, p, limit, side | i, pb);
    if (swap && raw.size() > before) {
      RawPoint& r = raw.back();
      std::swap(r.pa, r.pb);
      r.n = -r.n;
    }
  }
}

// Convex against convex: the face axis of greatest separation gives one normal for the whole
// manifold; points of each body near the other's face become contacts.

void Step::convex_convex(const MeshData& ma, const Pose& pa, const MeshData& mb, const Pose& pb,
                         float limit) {
  // Separation along each face normal of `ref`: the incident hull's lowest vertex. The normal
  // is turned into the incident frame once, so no vertex is transformed. The first beyond the
  // limit ends the search: nothing touches.
  auto face_separation = [limit](const MeshData& ref, const Pose& rp, const MeshData& inc,
                                 const Pose& ip, std::size_t& best_plane) {
    const Pose to_ref = rp.inverse() * ip;
    const Quat to_inc = conjugate(to_ref.q);
    const std::vector<Vec3>& verts = inc.mesh.vertices;
    float best = -1e30f;
    for (std::size_t k = 0; k < ref.planes.size(); ++k) {
      const Vec3 n(ref.planes[k]);
      const Vec3 n_inc = rotate(to_inc, n);
      const float offset = glm::dot(n, to_ref.p) + ref.planes[k].w;
      float lo = 1e30f;
      for (const Vec3& v : verts) lo = std::min(lo, glm::dot(n_inc, v));
      if (lo + offset > best) best = lo + offset, best_plane = k;
      if (best > limit) break;
    }
    return best;
  };
  std::size_t plane_a = 0, plane_b = 0;
  const float sep_b = face_separation(mb, pb, ma, pa, plane_b);
  if (sep_b > limit) return;
  const float sep_a = face_separation(ma, pa, mb, pb, plane_a);
  if (sep_a > limit) return;
  // Crossed edges (a box edge-down across another's edge): the closest points of the two
  // edges, with their cross product as the normal, when that axis separates clearly most.
  const Pose b_in_a = pa.inverse() * pb;
  const EdgeAxis edge = edge_separation(ma, mb, b_in_a, limit);
  if (edge.found && edge.sep > limit) return;
  // An edge axis along the best face's normal (parallel edges in that face) is that face.
  const Vec3 face_n =
      sep_b >= sep_a ? b_in_a.apply_direction(Vec3(mb.planes[plane_b])) : Vec3(ma.planes[plane_a]);
  const bool same_axis = std::fabs(glm::dot(edge.u, face_n)) > 0.999f;
  if (edge.found && !same_axis && edge.sep > std::max(sep_a, sep_b) + kEdgeTolerance) {
    const auto* ea = supporting_edge(ma, edge.dir_a, edge.u);
    const auto* eb = supporting_edge(mb, edge.dir_b, rotate(conjugate(b_in_a.q), -edge.u));
    if (!ea || !eb) return;
    Vec3 on_a, on_b;
    closest_between_segments(ma.mesh.vertices[(*ea)[0]], ma.mesh.vertices[(*ea)[1]],
                             b_in_a.apply(mb.mesh.vertices[(*eb)[0]]),
                             b_in_a.apply(mb.mesh.vertices[(*eb)[1]]), on_a, on_b);
    const float s = glm::dot(on_b - on_a, edge.u);
    if (s > limit) return;
    const auto ia = static_cast<std::uint32_t>(ea - ma.edges.data());
    const auto ib = static_cast<std::uint32_t>(eb - mb.edges.data());
    raw.push_back({pa.apply(on_a), pa.apply(on_b), s, kEdgeFeature | (ia << 12) | (ib & 0xfffu),
                   pa.apply_direction(edge.u)});
    normal_in_b = false;
    return;
  }
  const bool ref_is_b = sep_b >= sep_a - 0.1f * kLinearSlop;
  normal_in_b = ref_is_b;
  const MeshData& ref = ref_is_b ? mb : ma;
  const MeshData& inc = ref_is_b ? ma : mb;
  const Pose& rp = ref_is_b ? pb : pa;
  const Pose& ip = ref_is_b ? pa : pb;
  const Vec4 rplane = ref.planes[ref_is_b ? plane_b : plane_a];
  const Vec3 n_ref_local(rplane);
  const Vec3 n_ref = rp.apply_direction(n_ref_local);
  const Vec3 n = ref_is_b ? -n_ref : n_ref;  // from A to B
  const std::uint32_t inc_side = ref_is_b ? 0 : kSideB, ref_side = ref_is_b ? kSideB : 0;
  const std::size_t first = raw.size();

  auto inside_others = [](const MeshData& m, const Vec3& p, const Vec3& skip) {
    for (const Vec4& pl : m.planes) {
      if (glm::dot(Vec3(pl), skip) > 0.999f) continue;
      if (glm::dot(Vec3(pl), p) + pl.w > kLinearSlop) return false;
    }
    return true;
  };
  // Incident points near the reference face.
  const Pose inc_to_ref = rp.inverse() * ip;
  for (std::uint32_t i = 0; i < inc.points.size(); ++i) {
    const Vec3 p = inc_to_ref.apply(inc.points[i]);
    const float d = glm::dot(n_ref_local, p) + rplane.w;
    if (d > limit || !inside_others(ref, p, n_ref_local)) continue;
    const Vec3 on_inc = ip.apply(inc.points[i]);
    const Vec3 on_ref = rp.apply(p - d * n_ref_local);
    if (ref_is_b) {
      raw.push_back({on_inc, on_ref, d, inc_side | i, n});
    } else {
      raw.push_back({on_ref, on_inc, d, inc_side | i, n});
    }
  }
  // Incident edges that cross the reference face with neither end over it (a box lying across
  // another's edge): the ends of the part over the face.
  const std::size_t ref_plane = ref_is_b ? plane_b : plane_a;
  for (std::uint32_t i = 0; i < inc.edges.size(); ++i) {
    const Vec3 p = inc_to_ref.apply(inc.mesh.vertices[inc.edges[i][0]]);
    const Vec3 q = inc_to_ref.apply(inc.mesh.vertices[inc.edges[i][1]]);
    float t0 = 0, t1 = 1;
    if (!clip_to_face(ref.planes, ref_plane, p, q, t0, t1)) continue;
    for (int end = 0; end < 2; ++end) {
      const float t = end == 0 ? t0 : t1;
      if (t <= 0.01f || t >= 0.99f) continue;  // an end or the midpoint: a point already
      if (std::fabs(t - 0.5f) < 0.01f) continue;
      const Vec3 x = p + (q - p) * t;
      const float d = glm::dot(n_ref_local, x) + rplane.w;
      if (d > limit) continue;
      const Vec3 on_inc = rp.apply(x), on_ref = rp.apply(x - d * n_ref_local);
      const std::uint32_t feature = kEdgeFeature | inc_side | (i * 2 + end);
      if (ref_is_b) {
        raw.push_back({on_inc, on_ref, d, feature, n});
      } else {
        raw.push_back({on_ref, on_inc, d, feature, n});
      }
    }
  }
  // Reference points near the incident body's most opposed face.
  const Vec3 n_in_inc = ip.inverse().apply_direction(-n_ref);
  std::size_t opposed = 0;
  float most = -2;
  for (std::size_t k = 0; k < inc.planes.size(); ++k) {
    const float c = glm::dot(Vec3(inc.planes[k]), n_in_inc);
    if (c > most) most = c, opposed = k;
  }
  const Vec4 iplane = inc.planes[opposed];
  const Pose ref_to_inc = ip.inverse() * rp;
  for (std::uint32_t i = 0; i < ref.points.size(); ++i) {
    const Vec3 u = ref_to_inc.apply(ref.points[i]);
    const float d = glm::dot(Vec3(iplane), u) + iplane.w;
    if (d > limit || !inside_others(inc, u, Vec3(iplane))) continue;
    const Vec3 on_ref = rp.apply(ref.points[i]);
    bool duplicate = false;
    for (std::size_t k = first; k < raw.size() && !duplicate; ++k) {
      const Vec3 other = ref_is_b ? raw[k].pb : raw[k].pa;
      duplicate = glm::distance(other, on_ref) < 2 * kLinearSlop;
    }
    if (duplicate) continue;
    const Vec3 on_inc = ip.apply(u - d * Vec3(iplane));
    if (ref_is_b) {
      raw.push_back({on_inc, on_ref, d, ref_side | i, n});
    } else {
      raw.push_back({on_ref, on_inc, d, ref_side | i, n});
    }
  }
}

// At most four points per manifold, all within a slop of the deepest: an extreme one along
// a tangent (stable from step to step, which keeps the warm start), the farthest from it,
// and the two that span the largest area with them. Redundant points only make
// Gauss-Seidel lopsided; points well above the deepest are not yet touching.

void Step::reduce() {
  if (raw.size() <= 1) return;
  float s_min = raw[0].s;
  for (const RawPoint& r : raw) s_min = std::min(s_min, r.s);
  std::vector<RawPoint>& near = near_points;
  near.clear();
  for (const RawPoint& r : raw) {
    if (r.s <= s_min + kLinearSlop) near.push_back(r);
  }
  if (near.size() <= 4) {
    raw.swap(near);
    return;
  }
  Vec3 t1, t2;
  tangents(near[0].n, t1, t2);
  std::size_t keep[4] = {0, 0, 0, 0};
  for (std::size_t i = 1; i < near.size(); ++i) {
    const float di = glm::dot(near[i].pa, t1), dk = glm::dot(near[keep[0]].pa, t1);
    if (di < dk - 1e-5f || (di < dk + 1e-5f && near[i].feature < near[keep[0]].feature)) {
      keep[0] = i;
    }
  }
  const Vec3 p0 = near[keep[0]].pa;
  float best = -1;
  for (std::size_t i = 0; i < near.size(); ++i) {
    const float d = glm::distance(near[i].pa, p0);
    if (d > best) best = d, keep[1] = i;
  }
  const Vec3 p1 = near[keep[1]].pa;
  const Vec3 n = near[keep[0]].n;
  float most = 0, least = 0;
  keep[2] = keep[3] = keep[0];
  for (std::size_t i = 0; i < near.size(); ++i) {
    const float area = glm::dot(glm::cross(p1 - p0, near[i].pa - p0), n);
    if (area > most) most = area, keep[2] = i;
    if (area < least) least = area, keep[3] = i;
  }
  raw.clear();
  for (std::size_t k = 0; k < 4; ++k) {
    bool dup = false;
    for (std::size_t j = 0; j < k; ++j) dup |= keep[j] == keep[k];
    if (!dup) raw.push_back(near[keep[k]]);
  }
}

// Appends a manifold for slots a, b (b may be a stationary model) from the raw points.

void Step::emit(std::uint32_t slot_a, std::uint32_t slot_b, bool b_static) {
  if (raw.empty()) return;
  reduce();
  const Material& ma = w.slots[slot_a].material;
  const Material& mb = w.slots[slot_b].material;
  Manifold m;
  m.slot_a = slot_a;
  m.slot_b = slot_b;
  m.a = body_of[slot_a];
  m.b = b_static ? kNone : body_of[slot_b];
  m.friction = std::sqrt(ma.friction * mb.friction);
  m.restitution = std::max(ma.restitution, mb.restitution);
  // One normal per manifold: the deepest point's (convex pairs share one already).
  std::size_t deepest = 0;
  for (std::size_t i = 1; i < raw.size(); ++i) {
    if (raw[i].s < raw[deepest].s) deepest = i;
  }
  m.n = raw[deepest].n;
  tangents(m.n, m.t1, m.t2);
  m.first = static_cast<std::uint32_t>(points.size());
  const std::uint64_t key = pair_key(slot_a, slot_b);
  for (const RawPoint& r : raw) {
    // A point whose own normal disagrees strongly with the manifold's is another contact
    // region (e.g. a body in a corner): keep it, measured along the manifold normal.
    ContactPoint c;
    const float s = glm::dot(r.pb - r.pa, m.n);
    const float sep = glm::dot(r.n, m.n) > 0.7f ? r.s : s;
    c.key = {key, r.feature};
    const Vec3 mid = 0.5f * (r.pa + r.pb);
    const Vec3 xa = bodies[m.a].x0;
    const Vec3 xb = m.b == kNone ? mid : bodies[m.b].x0;
    c.anchor_a = mid - xa;
    c.anchor_b = mid - xb;
    c.base_separation = sep - glm::dot((xb + c.anchor_b) - (xa + c.anchor_a), m.n);
    if (sep < kLinearSlop) m.touching = true;
    points.push_back(c);
  }
  m.count = static_cast<std::uint32_t>(points.size()) - m.first;
  if (b_static && m.count > 0) bodies[m.a].near_static = true;
  manifolds.push_back(m);
  raw.clear();
}

// Two convex hulls: last step's manifold re-posed while B has barely moved relative to A since
// its points were found (each point's drift across the normal under kReuseDrift, the turn under
// kReuseTurn, the speculative reach no larger than it served); else convex_convex. The
// separations are re-taken from the poses, so a pile's settled pairs skip the search and keep
// their points where they touch.

void Step::convex_pair(std::uint32_t a, std::uint32_t b, const MeshData& ma, const Pose& pa,
                       const MeshData& mb, const Pose& pb, float limit) {
  const auto& cache = w.contacts->manifolds;
  const std::uint64_t key = pair_key(a, b);
  const auto it =
      std::lower_bound(cache.begin(), cache.end(), key,
                       [](const CachedManifold& m, std::uint64_t k) { return m.pair < k; });
  const Pose b_in_a = pa.inverse() * pb;
  CachedManifold entry;
  bool reused = false;
  if (it != cache.end() && it->pair == key && limit <= it->limit &&
      std::fabs(dot(b_in_a.q, it->b_in_a.q)) >= kReuseTurn) {
    reused = true;
    for (std::uint32_t k = 0; k < it->count && reused; ++k) {
      const CachedManifold::Point& c = it->points[k];
      RawPoint r;
      r.pa = pa.apply(c.on_a);
      r.pb = pb.apply(c.on_b);
      r.n = (c.n_in_b ? pb : pa).apply_direction(c.n);
      const Vec3 d = r.pb - r.pa;
      r.s = glm::dot(d, r.n);
      r.feature = c.feature;
      const Vec3 across = d - r.s * r.n;
      reused = glm::dot(across, across) <= kReuseDrift * kReuseDrift;
      if (r.s <= limit) raw.push_back(r);
    }
    if (reused) {
      entry = *it;
    } else {
      raw.clear();
    }
  }
  if (!reused) {
    convex_convex(ma, pa, mb, pb, limit);
    reduce();
    if (raw.size() > 4) raw.resize(4);  // reduce() keeps at most four
    entry.pair = key;
    entry.b_in_a = b_in_a;
    // Points within a slop of the deepest are all the manifold keeps: when those were inside
    // the reach, a longer reach finds no others.
    float s_min = 1e30f;
    for (const RawPoint& r : raw) s_min = std::min(s_min, r.s);
    entry.limit = s_min + kLinearSlop + kReuseDrift <= limit ? 1e30f : limit;
    entry.count = static_cast<std::uint32_t>(raw.size());
    for (std::uint32_t k = 0; k < entry.count; ++k) {
      const RawPoint& r = raw[k];
      entry.points[k] = {pa.to_local(r.pa), pb.to_local(r.pb),
                         rotate(conjugate((normal_in_b ? pb : pa).q), r.n), r.feature,
                         normal_in_b ? 1u : 0u};
    }
  }
  const std::size_t before = manifolds.size();
  emit(a, b, false);
  if (manifolds.size() > before) {
    manifolds.back().cached = static_cast<std::uint32_t>(built.size());
    built.push_back(entry);
  }
}

void Step::pair_contacts(std::uint32_t a, std::uint32_t b) {
  const MeshData& ma = w.meshes[w.slots[a].mesh.slot()];
  const MeshData& mb = w.meshes[w.slots[b].mesh.slot()];
  const Pose& pa = w.states[a].pose;
  const Pose& pb = w.states[b].pose;
  const float limit = w.def.contact_margin + reach(a) + reach(b);
  raw.clear();
  // The bounding spheres about the centres of mass are farther apart than the limit.
  const float bound = ma.radius + mb.radius + limit + kLinearSlop;
  if (glm::distance(pa.apply(ma.com), pb.apply(mb.com)) > bound) return;
  const ShapeKind sa = ma.shape, sb = mb.shape;
  if (sa == ShapeKind::Sphere && sb == ShapeKind::Sphere) {
    sphere_sphere(ma, pa, mb, pb, limit);
    const std::size_t before = manifolds.size();
    emit(a, b, false);
    if (manifolds.size() > before) {
      manifolds.back().sphere_a = ma.radius;
      manifolds.back().sphere_b = mb.radius;
    }
    return;
  } else if (sa == ShapeKind::Sphere) {
    sphere_against_mesh(ma, pa, mb, &pb, limit, false);
  } else if (sb == ShapeKind::Sphere) {
    sphere_against_mesh(mb, pb, ma, &pa, limit, true);
  } else if (sa == ShapeKind::Convex && sb == ShapeKind::Convex) {
    convex_pair(a, b, ma, pa, mb, pb, limit);
    return;
  } else {
    points_against_mesh(ma, pa, mb, &pb, limit, 0, false);
    points_against_mesh(mb, pb, ma, &pa, limit, kSideB, true);
  }
  emit(a, b, false);
}

// The face of `scene` (stationary) that a point p inside the geometry leaves by on its way to the
// body's centre: r becomes the contact on it (its depth, its outward normal reversed); geom its
// Embree geometry. False: no such face.

bool Step::face_toward(RTCScene scene, const Vec3& p, const Vec3& centre, RawPoint& r,
                       std::uint32_t& geom) {
  const Vec3 d = centre - p;
  const float len = glm::length(d);
  if (len < 1e-6f) return false;
  const RTCRayHit rh = first_hit(scene, p, d / len, len);
  if (rh.hit.geomID == RTC_INVALID_GEOMETRY_ID) return false;
  const Vec3 ng(rh.hit.Ng_x, rh.hit.Ng_y, rh.hit.Ng_z);
  const float nl = glm::length(ng);
  if (nl < 1e-12f || glm::dot(ng, d) <= 0) return false;  // not a face seen from inside
  r.n = -ng / nl;
  r.s = -rh.ray.tfar * glm::dot(d / len, ng / nl);
  r.pb = p + d * (rh.ray.tfar / len);
  geom = rh.hit.geomID;
  return true;
}

// The closest point to p on stationary triangle `prim` of Embree geometry `geom`.

Vec3 Step::static_closest(std::uint32_t geom, std::uint32_t prim, const Vec3& p) const {
  const Slot& s = w.slots[w.static_geom_to_slot[geom]];
  const Triangle& t = w.meshes[s.mesh.slot()].mesh.triangles[prim];
  return closest_point_on_triangle(p, s.world_vertices[t[0]], s.world_vertices[t[1]],
                                   s.world_vertices[t[2]])
      .point;
}

// A sphere on a face whose centre will be at `ahead` by the step's end: when its face ends
// there, the geometry's closest triangle then, if the sphere meets it at an edge or corner
// (its normal tilted from the face's); else kNone. Internal edges between coplanar triangles
// give the next triangle's face, not an edge.

std::uint32_t Step::edge_ahead(const ClosestQuery& hit, const Vec3& ahead, float radius) const {
  const Slot& s = w.slots[w.static_geom_to_slot[hit.geom]];
  const Triangle& t = w.meshes[s.mesh.slot()].mesh.triangles[hit.prim];
  const TriangleClosest near = closest_point_on_triangle(
      ahead, s.world_vertices[t[0]], s.world_vertices[t[1]], s.world_vertices[t[2]]);
  if (near.feature == TriangleFeature::Face) return kNone;
  std::vector<ClosestQuery> per_geom;
  ClosestQuery all;
  all.world = &w;
  all.p = ahead;
  all.per_geom = &per_geom;
  closest_on(w.static_scene, all, radius);
  for (const ClosestQuery& q : per_geom) {
    if (q.geom != hit.geom || !q.found || q.on_face) continue;
    const Vec3 d = q.point - ahead;
    const float len = glm::length(d);
    if (len > 1e-6f && glm::dot(d / len, q.normal) > -kEdgeTilt) return q.prim;
  }
  return kNone;
}

void Step::static_contacts(std::uint32_t a) {
  if (!w.static_scene || w.static_geom_to_slot.empty()) return;
  const MeshData& ma = w.meshes[w.slots[a].mesh.slot()];
  const Pose& pa = w.states[a].pose;
  const float limit = w.def.contact_margin + reach(a);
  const Vec3 centre = pa.apply(ma.com);
  raw.clear();
  if (ma.shape == ShapeKind::Sphere) {
    hits.clear();
    ClosestQuery all;
    all.world = &w;
    all.p = centre;
    all.per_geom = &hits;
    closest_on(w.static_scene, all, ma.radius + limit);
    std::sort(hits.begin(), hits.end(),
              [](const ClosestQuery& x, const ClosestQuery& y) { return x.geom < y.geom; });
    for (const ClosestQuery& hit : hits) {
      point_against(hit, centre, ma.radius + limit, 0, nullptr);
      if (raw.empty()) continue;
      RawPoint& r = raw.back();
      r.s -= ma.radius;
      r.pa = centre + r.n * ma.radius;
      if (r.s > limit) {
        raw.clear();
        continue;
      }
      // Beside the triangle's face (at an edge or corner, the normal tilted from the face's),
      // or on the face (or just past it) but over an edge of the geometry by the step's end: the
      // normal turns as the sphere moves, so refresh_sphere_normals re-takes it each substep.
      std::uint32_t edge_prim = kNone;
      if (!hit.on_face && glm::dot(r.n, hit.normal) > -kEdgeTilt) {
        edge_prim = hit.prim;
      } else {
        edge_prim = edge_ahead(hit, centre + w.states[a].v * dt, ma.radius + limit);
      }
      const std::size_t before = manifolds.size();
      emit(a, w.static_geom_to_slot[hit.geom], true);
      if (edge_prim != kNone && manifolds.size() > before) {
        Manifold& m = manifolds.back();
        m.edge_geom = hit.geom;
        m.edge_prim[0] = hit.prim;
        m.edge_prim[1] = edge_prim;
        m.edge_point = hit.point;
        m.edge_radius = ma.radius;
      }
    }
    return;
  }
  if (ma.shape == ShapeKind::Convex && reuse_statics(a, pa, limit)) return;
  // The stationary triangles near the body, once (none: nothing to touch); then each point
  // against those.
  gathered.clear();
  ClosestQuery around;
  around.world = &w;
  around.p = centre;
  around.gather = &gathered;
  closest_on(w.static_scene, around, ma.radius + limit + kLinearSlop);
  if (gathered.empty()) return;
  const bool use_gathered = gathered.size() <= 64;
  // Each point's manifold goes with the stationary model it touches.
  found.clear();
  for (std::uint32_t i = 0; i < ma.points.size(); ++i) {
    const Vec3 p = pa.apply(ma.points[i]);
    ClosestQuery q;
    q.world = &w;
    q.p = p;
    const bool hit = use_gathered ? closest_among(gathered, q, limit + kLinearSlop)
                                  : closest_on(w.static_scene, q, limit + kLinearSlop);
    if (!hit) continue;
    raw.clear();
    point_against(q, p, limit, i, nullptr);
    if (raw.empty()) continue;
    // A point inside a thin wall, nearer its far face than the face it came in by: that face
    // would push it on through. The face between it and the body's centre is the one.
    if (raw.back().s < 0 && glm::dot(centre - q.point, q.normal) < 0 &&
        !face_toward(w.static_scene, p, centre, raw.back(), q.geom)) {
      continue;
    }
    found.emplace_back(w.static_geom_to_slot[q.geom], raw.back());
  }
  raw.clear();
  if (ma.shape == ShapeKind::Convex && use_gathered) {
    const std::size_t points_end = found.size();
    mesh_edges_against(w, gathered, ma, pa, limit, found);
    // A body point at a stationary edge would take the normal of one face beside it (the
    // crease has none): where the edge test found that contact, its answer stands.
    std::size_t kept = 0;
    for (std::size_t i = 0; i < found.size(); ++i) {
      bool covered = false;
      for (std::size_t k = points_end; i < points_end && k < found.size() && !covered; ++k) {
        covered = found[k].first == found[i].first &&
                  glm::distance(found[k].second.pa, found[i].second.pa) < 2 * kLinearSlop;
      }
      if (!covered) found[kept++] = found[i];
    }
    found.resize(kept);
  }
  std::stable_sort(found.begin(), found.end(),
                   [](const auto& x, const auto& y) { return x.first < y.first; });
  // A convex body's reduced points are kept for reuse_statics.
  CachedStatic entry;
  entry.body = a;
  entry.pose = pa;
  entry.limit = limit;
  bool fits = ma.shape == ShapeKind::Convex;
  for (std::size_t i = 0; i < found.size();) {
    const std::uint32_t s = found[i].first;
    for (; i < found.size() && found[i].first == s; ++i) raw.push_back(found[i].second);
    reduce();
    fits = fits && entry.count + raw.size() <= CachedStatic::kMaxPoints;
    for (std::size_t k = 0; fits && k < raw.size(); ++k) {
      entry.points[entry.count++] = {pa.to_local(raw[k].pa), raw[k].pb, raw[k].n, raw[k].feature,
                                     s};
    }
    emit(a, s, true);
  }
  if (fits && entry.count > 0) built_statics.push_back(entry);
}

// Last step's stationary contacts of convex body a, re-posed, while the body has moved less than
// kReuseDrift and turned less than kReuseTurn since they were found, each point has drifted less
// than kReuseDrift across its normal, one is still within the reach, and the reach is no longer
// than the one they were found within (the stationary side does not move, but a body that
// wandered off, or reaches farther, might meet other geometry). False: find them again.

bool Step::reuse_statics(std::uint32_t a, const Pose& pa, float limit) {
  const auto& cache = w.contacts->statics;
  const auto it =
      std::lower_bound(cache.begin(), cache.end(), a,
                       [](const CachedStatic& c, std::uint32_t body) { return c.body < body; });
  if (it == cache.end() || it->body != a || limit > it->limit ||
      glm::distance(pa.p, it->pose.p) > kReuseDrift ||
      std::fabs(dot(pa.q, it->pose.q)) < kReuseTurn) {
    return false;
  }
  bool within = false;
  RawPoint now[CachedStatic::kMaxPoints];
  for (std::uint32_t k = 0; k < it->count; ++k) {
    const CachedStatic::Point& c = it->points[k];
    RawPoint& r = now[k];
    r.pa = pa.apply(c.on_body);
    r.pb = c.on_static;
    r.n = c.n;
    r.feature = c.feature;
    const Vec3 d = r.pb - r.pa;
    r.s = glm::dot(d, r.n);
    const Vec3 across = d - r.s * r.n;
    if (glm::dot(across, across) > kReuseDrift * kReuseDrift) return false;
    within |= r.s <= limit;
  }
  if (!within) return false;
  for (std::uint32_t k = 0; k < it->count;) {
    const std::uint32_t s = it->points[k].slot;
    raw.clear();
    for (; k < it->count && it->points[k].slot == s; ++k) {
      if (now[k].s <= limit) raw.push_back(now[k]);
    }
    emit(a, s, true);
  }
  built_statics.push_back(*it);
  return true;
}

void Step::add_body(std::uint32_t slot) {
  if (body_of[slot] != kNone) return;
  const Slot& s = w.slots[slot];
  const BodyState& st = w.states[slot];
  SolverBody b;
  b.slot = slot;
  b.x = b.x0 = st.pose.apply(s.com_local);
  b.q = b.q0 = st.pose.q;
  b.v = st.v;
  b.w = st.w;
  b.dynamic = s.kind == ModelKind::Dynamic;
  b.inv_mass = b.dynamic ? s.inv_mass : 0.0f;
  b.inv_inertia = b.dynamic ? w.inv_inertia_world(slot) : Mat3(0.0f);
  if (b.dynamic) b.inertia_local = glm::inverse(s.inv_inertia_local);
  b.round = w.meshes[s.mesh.slot()].shape == ShapeKind::Sphere;
  b.radius = w.meshes[s.mesh.slot()].radius;
  body_of[slot] = static_cast<std::uint32_t>(bodies.size());
  bodies.push_back(b);
}

// A sleeping body touched by an awake one: in the solver like stationary geometry.

void Step::add_frozen(std::uint32_t slot) {
  if (body_of[slot] != kNone) return;
  add_body(slot);
  SolverBody& b = bodies.back();
  b.frozen = true;
  b.dynamic = false;
  b.inv_mass = 0;
  b.inv_inertia = Mat3(0.0f);
  b.v = b.w = Vec3(0.0f);
  b.x_sub = b.x;
  b.q_sub = b.q;
}

// Wakes what an awake or moving body touches while it sleeps. An awake dynamic body that runs
// into it faster than wake_speed wakes the sleeper alone (it wakes its own neighbours in turn
// if it moves); slower ones leave it asleep: narrow_phase freezes it. A moving kinematic or a
// held body wakes the sleepers it touches and those resting on them, transitively upwards
// (the touching pairs remembered from the last step whose other body's centre of mass is
// higher, by half the lower one's bounding radius): they lose their support if it pushes the
// sleeper away. Not the whole touching group: an avatar brushing a settled pile woke all of it
// (the broad phase pairs a kinematic body with a sleeper only while it moves).

bool Step::wake_touched() {
  std::vector<std::uint32_t> to_wake, flood;
  for (auto [a, b] : pairs) {
    const bool sa = w.slots[a].sleeping, sb = w.slots[b].sleeping;
    if (sa == sb) continue;
    const std::uint32_t sleeper = sa ? a : b, other = sa ? b : a;
    const Slot& o = w.slots[other];
    const bool pusher = o.kind == ModelKind::Dynamic && o.held_by == kNone;
    if (pusher && !runs_into(other)) continue;
    raw.clear();
    const std::size_t m0 = manifolds.size(), p0 = points.size(), c0 = built.size();
    add_body(a);
    add_body(b);
    pair_contacts(a, b);
    bool touch = false;
    for (std::size_t i = m0; i < manifolds.size(); ++i) touch |= manifolds[i].count > 0;
    manifolds.resize(m0);
    points.resize(p0);
    built.resize(c0);
    if (touch) (pusher ? to_wake : flood).push_back(sleeper);
  }
  if (to_wake.empty() && flood.empty()) return false;
  for (std::uint32_t s : to_wake) w.wake(s);
  if (flood.empty()) return true;
  // The remembered touching pairs as adjacency lists (both directions, by slot), once.
  auto& edges = w.scratch->wake_edges;
  edges.clear();
  for (std::uint64_t k : w.contacts->touching) {
    const auto a = static_cast<std::uint32_t>(k >> 32), b = static_cast<std::uint32_t>(k);
    if (a >= w.slots.size() || b >= w.slots.size()) continue;
    edges.emplace_back(a, b);
    edges.emplace_back(b, a);
  }
  std::sort(edges.begin(), edges.end());
  const float g = glm::length(w.def.gravity);
  const Vec3 up = g > 0 ? -w.def.gravity / g : Vec3(0.0f);
  while (!flood.empty()) {
    const std::uint32_t s = flood.back();
    flood.pop_back();
    if (!w.slots[s].sleeping) continue;
    w.wake(s);
    if (g == 0) continue;  // nothing rests on anything
    // Resting on it: a centre of mass higher by over half its bounding radius (its neighbours
    // side by side in a layer differ by millimetres).
    const float height = glm::dot(com(s), up) + 0.5f * w.meshes[w.slots[s].mesh.slot()].radius;
    auto it = std::lower_bound(edges.begin(), edges.end(), std::make_pair(s, 0u));
    for (; it != edges.end() && it->first == s; ++it) {
      const std::uint32_t other = it->second;
      const Slot& so = w.slots[other];
      if (so.alive && so.sleeping && so.kind == ModelKind::Dynamic &&
          glm::dot(com(other), up) > height) {
        flood.push_back(other);
      }
    }
  }
  return true;
}

void Step::narrow_phase() {
  body_of.assign(w.slots.size(), kNone);
  bodies.clear();
  if (wake_touched()) active_pairs();
  body_of.assign(w.slots.size(), kNone);
  bodies.clear();
  manifolds.clear();
  points.clear();
  for (std::uint32_t i = 0; i < w.slots.size(); ++i) {
    if (awake_dynamic(i) || (w.slots[i].alive && w.slots[i].kind == ModelKind::Kinematic)) {
      add_body(i);
    }
  }
  // Pairs with a sleeping side first, in order: the sleeper joins the solver frozen (this adds
  // bodies, so on this thread); then the awake pairs and the stationary contacts in tasks.
  auto& awake_pairs = w.scratch->awake_pairs;
  awake_pairs.clear();
  for (auto [a, b] : pairs) {
    const bool sa = w.slots[a].sleeping, sb = w.slots[b].sleeping;
    if (sa && sb) continue;
    if (!sa && !sb) {
      awake_pairs.emplace_back(a, b);
      continue;
    }
    const std::size_t m0 = manifolds.size();
    const bool fresh = (sa || sb) && body_of[sa ? a : b] == kNone;
    if (sa || sb) add_frozen(sa ? a : b);
    pair_contacts(a, b);
    if (manifolds.size() > m0 && (sa || sb)) {
      frozen_manifolds.push_back(static_cast<std::uint32_t>(m0));
    } else if (fresh) {  // nothing touched: not in the solver after all
      body_of[bodies.back().slot] = kNone;
      bodies.pop_back();
    }
  }
  constexpr std::size_t kLanePairs = 64;
  if (!in_parallel(awake_pairs.size(), kLanePairs)) {
    // On one thread the lanes would be filled in order and copied in order: fill the step's
    // own arrays instead (the same manifolds and points, without the copy).
    for (auto [a, b] : awake_pairs) pair_contacts(a, b);
    static_contacts_all();
    return;
  }
  auto& lanes = w.scratch->lanes;
  const std::size_t pair_tasks = (awake_pairs.size() + kLanePairs - 1) / kLanePairs;
  if (lanes.size() < pair_tasks) lanes.resize(pair_tasks);
  in_tasks(awake_pairs.size(), kLanePairs, [&](std::size_t begin, std::size_t end) {
    Step lane(*this, lanes[begin / kLanePairs]);
    for (std::size_t k = begin; k < end; ++k)
      lane.pair_contacts(awake_pairs[k].first, awake_pairs[k].second);
  });
  merge_lanes(pair_tasks);
  static_contacts_all();
}

// The first `tasks` lanes' manifolds and points appended to the step's, in lane order.

void Step::merge_lanes(std::size_t tasks) {
  for (std::size_t t = 0; t < tasks; ++t) {
    const ContactLane& lane = w.scratch->lanes[t];
    const auto offset = static_cast<std::uint32_t>(points.size());
    const auto cached = static_cast<std::uint32_t>(built.size());
    for (Manifold m : lane.manifolds) {
      m.first += offset;
      if (m.cached != kNone) m.cached += cached;
      manifolds.push_back(m);
    }
    points.insert(points.end(), lane.points.begin(), lane.points.end());
    built.insert(built.end(), lane.built.begin(), lane.built.end());
    built_statics.insert(built_statics.end(), lane.built_statics.begin(), lane.built_statics.end());
  }
}

// task(begin, end) over [0, count) in ranges of `chunk`: on the world's jobs when it has more
// than one thread and there is more than one range, else in order on this thread.

bool Step::in_parallel(std::size_t count, std::size_t chunk) const {
  return w.jobs && w.jobs->threads() > 1 && count > chunk;
}

void Step::in_tasks(std::size_t count, std::size_t chunk,
                    const std::function<void(std::size_t, std::size_t)>& task) const {
  if (in_parallel(count, chunk)) {
    w.jobs->parallel_for(count, chunk, task);
    return;
  }
  for (std::size_t b = 0; b < count; b += chunk) task(b, std::min(count, b + chunk));
}

// Every awake body's contacts with stationary geometry: independent of each other, in tasks of
// kLaneBodies bodies on the world's jobs, merged in slot order.

void Step::static_contacts_all() {
  constexpr std::size_t kLaneBodies = 32;
  auto& movers = w.scratch->movers;
  movers.clear();
  for (std::uint32_t i = 0; i < w.slots.size(); ++i) {
    if (awake_dynamic(i)) movers.push_back(i);
  }
  if (!in_parallel(movers.size(), kLaneBodies)) {  // in order on this thread, as above
    for (std::uint32_t a : movers) static_contacts(a);
    return;
  }
  const std::size_t tasks = (movers.size() + kLaneBodies - 1) / kLaneBodies;
  auto& lanes = w.scratch->lanes;
  if (lanes.size() < tasks) lanes.resize(tasks);
  auto run = [&](std::size_t begin, std::size_t end) {
    Step lane(*this, lanes[begin / kLaneBodies]);
    for (std::size_t k = begin; k < end; ++k) lane.static_contacts(movers[k]);
  };
  in_tasks(movers.size(), kLaneBodies, run);
  merge_lanes(tasks);
}

}  // namespace vw::dyn
