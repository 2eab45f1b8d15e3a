// The rigid-body step: broad phase (sweep and prune), narrow phase (contact points from the
// shapes, closest points on Embree BVHs), a soft-step sequential-impulse solver with substeps
// (warm starting, Coulomb friction, restitution, speculative contacts against tunnelling),
// islands and sleeping. Single-threaded and ordered by slot: the same inputs give the same bits.
#include <algorithm>
#include <cmath>
#include <numeric>

#include <glm/geometric.hpp>
#include <glm/matrix.hpp>

#include "contact_cache.hpp"
#include "vw/geometry/closest.hpp"
#include "world_impl.hpp"

namespace vw {
namespace {

constexpr float kLinearSlop = 0.005f;  // m: touching, and the tolerance of face tests
constexpr float kMaxAngularSpeed = 100.0f;
constexpr std::uint32_t kSideB = 0x80000000u;

std::uint64_t pair_key(std::uint32_t a, std::uint32_t b) {
  return (std::uint64_t{a} << 32) | b;
}

// --- closest points on Embree scenes --------------------------------------------------------

struct ClosestQuery {
  const World::Impl* world = nullptr;
  const MeshData* mesh = nullptr;  // query in this mesh's frame; null: the static scene
  Vec3 p{0.0f};
  bool found = false;
  float dist2 = 0;
  Vec3 point{0.0f};
  Vec3 normal{0.0f};  // the triangle's outward (CCW) unit normal
  bool on_face = false;
  std::uint32_t geom = 0, prim = 0;
  // Collect mode: the closest triangle of every geometry within the radius (a ball in a
  // corner touches the floor and the wall).
  std::vector<ClosestQuery>* per_geom = nullptr;
  // Gather mode: every triangle within the radius, for many points near one place.
  struct Candidate {
    std::uint32_t geom, prim;
    Vec3 a, b, c, n;
  };
  std::vector<Candidate>* gather = nullptr;
};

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

// --- solver data ------------------------------------------------------------------------------

struct SolverBody {
  std::uint32_t slot;
  Vec3 x, x0;  // centre of mass now and at the step's start
  Quat q, q0;
  Quat dq = Quat::identity();  // q * q0^-1: the rotation so far this step
  Vec3 x_sub{0.0f};            // centre of mass and rotation at the substep's start (sweeps)
  Quat q_sub = Quat::identity();
  Vec3 v, w;
  float inv_mass;
  Mat3 inv_inertia;
  Mat3 inertia_local{0.0f};  // about the centre of mass, mesh frame (for the gyroscopic term)
  bool dynamic;
  bool touched = false;      // had a contact point this step
  bool turning = false;      // turns fast: contact rows re-evaluated each substep
  Vec3 turn_offset{0.0f};    // midpoint minus end angular velocity of the gyroscopic update
  bool round = false;        // a sphere: its contact points do not turn with it
  bool near_static = false;  // has a contact (maybe speculative) on stationary geometry

  // A contact point's lever arm now, from the one at the step's start.
  Vec3 lever(const Vec3& anchor) const { return round ? anchor : rotate(dq, anchor); }
};

// One row of the contact Jacobian: the angular parts r x d for each body and their images
// under the inverse inertia, computed once per step.
struct Jacobian {
  Vec3 ra, rb, ia, ib;
};

struct ContactPoint {
  Vec3 anchor_a, anchor_b;  // from each centre of mass at the step's start (world axes)
  Jacobian j[3];            // along n, t1, t2
  float base_separation;    // s0 - dot(pb0 - pa0, n): current s = dot(pb - pa, n) + this
  float normal_mass, tangent_mass[2];
  float normal_impulse = 0, tangent_impulse[2] = {0, 0}, max_normal_impulse = 0;
  float relative_velocity = 0;
  FeatureKey key;
};

struct Manifold {
  std::uint32_t a, b;  // solver body indices; b == kNone against stationary geometry
  std::uint32_t slot_a, slot_b;
  Vec3 n, t1, t2;  // n from A to B
  float friction, restitution;
  std::uint32_t first, count;
  bool touching = false;
  // Two spheres: the normal is the line of centres, re-evaluated every substep (radii > 0).
  float sphere_a = 0, sphere_b = 0;
  bool apart = false;  // spheres that will not meet within this substep: nothing to solve
};

// Points found by the shape tests before they become solver contacts.
struct RawPoint {
  Vec3 pa, pb;  // on A's and on B's surface, world
  float s;      // separation along n
  std::uint32_t feature;
  Vec3 n;  // for per-point shapes the normal may differ point by point
};

void tangents(const Vec3& n, Vec3& t1, Vec3& t2) {
  t1 = std::fabs(n.x) < 0.57735f ? glm::normalize(glm::cross(n, Vec3(1, 0, 0)))
                                 : glm::normalize(glm::cross(n, Vec3(0, 1, 0)));
  t2 = glm::cross(n, t1);
}

}  // namespace

void World::Impl::dynamics_forget(std::uint32_t slot) {
  // The removed model's neighbours lose their support: wake them.
  for (std::uint64_t k : contacts->touching) {
    const auto a = static_cast<std::uint32_t>(k >> 32), b = static_cast<std::uint32_t>(k);
    if (a == slot && b < slots.size() && slots[b].alive && slots[b].kind == ModelKind::Dynamic) {
      wake(b);
    }
    if (b == slot && a < slots.size() && slots[a].alive && slots[a].kind == ModelKind::Dynamic) {
      wake(a);
    }
  }
  std::erase_if(contacts->impulses, [slot](const CachedImpulse& c) {
    return static_cast<std::uint32_t>(c.key.pair >> 32) == slot ||
           static_cast<std::uint32_t>(c.key.pair) == slot;
  });
  std::erase_if(contacts->touching, [slot](std::uint64_t k) {
    return static_cast<std::uint32_t>(k >> 32) == slot || static_cast<std::uint32_t>(k) == slot;
  });
  std::erase(sweep_order, slot);
}

namespace {

// Everything one step needs, gathered so that the phases below read as a table of contents.
}  // namespace

// The step's working arrays, kept by the world between steps so that a step allocates nothing
// once the world has settled in.
struct SweepBox {
  Vec3 lo, hi;
};

struct DynamicsScratch {
  std::vector<SweepBox> boxes;
  std::vector<SolverBody> bodies;
  std::vector<std::uint32_t> body_of;                          // slot -> solver body, or kNone
  std::vector<std::pair<std::uint32_t, std::uint32_t>> pairs;  // slots, a < b
  std::vector<Manifold> manifolds;
  std::vector<ContactPoint> points;
  std::vector<RawPoint> raw, near;
  std::vector<ClosestQuery::Candidate> gathered;
};

void DynamicsScratchDeleter::operator()(DynamicsScratch* s) const {
  delete s;
}

namespace {

struct Step {
  Step(World::Impl& world, float step_dt)
      : w(world),
        dt(step_dt),
        bodies(world.scratch->bodies),
        body_of(world.scratch->body_of),
        pairs(world.scratch->pairs),
        manifolds(world.scratch->manifolds),
        points(world.scratch->points),
        raw(world.scratch->raw),
        near_points(world.scratch->near),
        gathered(world.scratch->gathered) {
    bodies.clear();
    manifolds.clear();
    points.clear();
    raw.clear();
  }
  World::Impl& w;
  float dt;
  std::vector<SolverBody>& bodies;
  std::vector<std::uint32_t>& body_of;
  std::vector<std::pair<std::uint32_t, std::uint32_t>>& pairs;
  std::vector<Manifold>& manifolds;
  std::vector<ContactPoint>& points;
  std::vector<RawPoint>& raw;
  std::vector<RawPoint>& near_points;
  std::vector<ClosestQuery::Candidate>& gathered;

  double clock() const { return w.def.clock ? w.def.clock() : 0.0; }

  Vec3 com(std::uint32_t slot) const { return w.states[slot].pose.apply(w.slots[slot].com_local); }

  bool awake_dynamic(std::uint32_t slot) const {
    const Slot& s = w.slots[slot];
    return s.alive && s.kind == ModelKind::Dynamic && !s.sleeping;
  }
  bool moving_kinematic(std::uint32_t slot) const {
    const Slot& s = w.slots[slot];
    const BodyState& st = w.states[slot];
    return s.alive && s.kind == ModelKind::Kinematic &&
           (glm::dot(st.v, st.v) > 0 || glm::dot(st.w, st.w) > 0);
  }

  // How far a body's surface can travel this step: for speculative contacts and the AABBs.
  float reach(std::uint32_t slot) const {
    const BodyState& st = w.states[slot];
    const MeshData& m = w.meshes[w.slots[slot].mesh.slot()];
    return (glm::length(st.v) + glm::length(st.w) * m.radius) * dt;
  }

  void kinematic_velocities() {
    for (std::uint32_t i = 0; i < w.slots.size(); ++i) {
      Slot& s = w.slots[i];
      if (!s.alive || s.kind != ModelKind::Kinematic) continue;
      BodyState& st = w.states[i];
      if (!s.has_target) {
        if (s.target_driven) st.v = Vec3(0.0f), st.w = Vec3(0.0f);
        s.target_driven = false;
        continue;
      }
      s.target_driven = true;
      const Vec3 c0 = st.pose.apply(s.com_local), c1 = s.target.apply(s.com_local);
      st.v = (c1 - c0) / dt;
      Quat dq = s.target.q * conjugate(st.pose.q);
      if (dq.a < 0) dq = -dq;
      const AxisAngle aa = to_axis_angle(dq);
      st.w = aa.axis_defined ? aa.axis * (aa.angle / dt) : Vec3(0.0f);
    }
  }

  // Sweep and prune on x over the movable models' swept AABBs. The order persists between
  // steps, so the insertion sort does little work while the world changes slowly.
  void broad_phase() {
    auto& boxes = w.scratch->boxes;
    boxes.resize(w.slots.size());
    auto& order = w.sweep_order;
    std::size_t movable = 0;
    for (std::uint32_t i = 0; i < w.slots.size(); ++i) {
      const Slot& s = w.slots[i];
      if (!s.alive || s.kind == ModelKind::Stationary) continue;
      ++movable;
      const MeshData& m = w.meshes[s.mesh.slot()];
      const Pose& pose = w.states[i].pose;
      const Mat3 r = to_matrix(pose.q);
      const Vec3 c = pose.apply(0.5f * (m.aabb_min + m.aabb_max));
      const Vec3 h = 0.5f * (m.aabb_max - m.aabb_min);
      Vec3 e{0.0f};
      for (int k = 0; k < 3; ++k) e += glm::abs(r[k]) * h[k];
      const float grow = w.def.contact_margin + reach(i);
      boxes[i] = {c - e - grow, c + e + grow};
    }
    bool stale = order.size() != movable;
    for (std::size_t k = 0; k < order.size() && !stale; ++k) {
      const std::uint32_t i = order[k];
      stale = i >= w.slots.size() || !w.slots[i].alive || w.slots[i].kind == ModelKind::Stationary;
    }
    if (stale) {
      order.clear();
      for (std::uint32_t i = 0; i < w.slots.size(); ++i) {
        if (w.slots[i].alive && w.slots[i].kind != ModelKind::Stationary) order.push_back(i);
      }
    }
    auto before = [&boxes](std::uint32_t a, std::uint32_t b) {
      return boxes[a].lo.x < boxes[b].lo.x || (boxes[a].lo.x == boxes[b].lo.x && a < b);
    };
    for (std::size_t k = 1; k < order.size(); ++k) {
      const std::uint32_t x = order[k];
      std::size_t j = k;
      for (; j > 0 && before(x, order[j - 1]); --j) order[j] = order[j - 1];
      order[j] = x;
    }
    pairs.clear();
    for (std::size_t i = 0; i < order.size(); ++i) {
      const std::uint32_t a = order[i];
      for (std::size_t j = i + 1; j < order.size(); ++j) {
        const std::uint32_t b = order[j];
        if (boxes[b].lo.x > boxes[a].hi.x) break;
        if (boxes[a].hi.y < boxes[b].lo.y || boxes[b].hi.y < boxes[a].lo.y) continue;
        if (boxes[a].hi.z < boxes[b].lo.z || boxes[b].hi.z < boxes[a].lo.z) continue;
        const bool da = w.slots[a].kind == ModelKind::Dynamic;
        const bool db = w.slots[b].kind == ModelKind::Dynamic;
        if (!da && !db) continue;  // kinematic against kinematic: nobody moves in response
        const bool active =
            awake_dynamic(a) || awake_dynamic(b) || moving_kinematic(a) || moving_kinematic(b);
        if (!active) continue;
        pairs.emplace_back(std::min(a, b), std::max(a, b));
      }
    }
    // No sort needed: the sweep's order is itself a function of the state, so deterministic.
  }

  // --- shape tests: each appends RawPoints with normals from A to B -------------------------

  // A point p of A (world) against B's surface given by a closest-point query.
  void point_against(const ClosestQuery& q, const Vec3& p, float limit, std::uint32_t feature,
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

  void sphere_against_mesh(const MeshData& ma, const Pose& pa, const MeshData& mb, const Pose* pb,
                           float limit, bool swap) {
    const Vec3 c = pa.apply(ma.com);
    ClosestQuery q;
    q.world = &w;
    q.mesh = pb ? &mb : nullptr;
    q.p = pb ? pb->to_local(c) : c;
    closest_on(pb ? mb.blas : w.static_scene, q, ma.radius + limit);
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

  void sphere_sphere(const MeshData& ma, const Pose& pa, const MeshData& mb, const Pose& pb,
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
  void points_against_mesh(const MeshData& ma, const Pose& pa, const MeshData& mb, const Pose* pb,
                           float limit, std::uint32_t side, bool swap) {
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
  void convex_convex(const MeshData& ma, const Pose& pa, const MeshData& mb, const Pose& pb,
                     float limit) {
    // Separation along each face normal of `ref`: the incident hull's lowest vertex. The normal
    // is turned into the incident frame once, so no vertex is transformed.
    auto face_separation = [](const MeshData& ref, const Pose& rp, const MeshData& inc,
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
      }
      return best;
    };
    std::size_t plane_a = 0, plane_b = 0;
    const float sep_b = face_separation(mb, pb, ma, pa, plane_b);
    if (sep_b > limit) return;
    const float sep_a = face_separation(ma, pa, mb, pb, plane_a);
    if (sep_a > limit) return;
    const bool ref_is_b = sep_b >= sep_a - 0.1f * kLinearSlop;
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
  void reduce() {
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
  void emit(std::uint32_t slot_a, std::uint32_t slot_b, bool b_static) {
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

  void pair_contacts(std::uint32_t a, std::uint32_t b) {
    const MeshData& ma = w.meshes[w.slots[a].mesh.slot()];
    const MeshData& mb = w.meshes[w.slots[b].mesh.slot()];
    const Pose& pa = w.states[a].pose;
    const Pose& pb = w.states[b].pose;
    const float limit = w.def.contact_margin + reach(a) + reach(b);
    raw.clear();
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
      convex_convex(ma, pa, mb, pb, limit);
    } else {
      points_against_mesh(ma, pa, mb, &pb, limit, 0, false);
      points_against_mesh(mb, pb, ma, &pa, limit, kSideB, true);
    }
    emit(a, b, false);
  }

  void static_contacts(std::uint32_t a) {
    if (!w.static_scene || w.static_geom_to_slot.empty()) return;
    const MeshData& ma = w.meshes[w.slots[a].mesh.slot()];
    const Pose& pa = w.states[a].pose;
    const float limit = w.def.contact_margin + reach(a);
    const Vec3 centre = pa.apply(ma.com);
    raw.clear();
    if (ma.shape == ShapeKind::Sphere) {
      std::vector<ClosestQuery> hits;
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
        emit(a, w.static_geom_to_slot[hit.geom], true);
      }
      return;
    }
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
    std::vector<std::pair<std::uint32_t, RawPoint>> found;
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
      if (!raw.empty()) found.emplace_back(w.static_geom_to_slot[q.geom], raw.back());
    }
    raw.clear();
    std::stable_sort(found.begin(), found.end(),
                     [](const auto& x, const auto& y) { return x.first < y.first; });
    for (std::size_t i = 0; i < found.size();) {
      const std::uint32_t s = found[i].first;
      for (; i < found.size() && found[i].first == s; ++i) raw.push_back(found[i].second);
      emit(a, s, true);
    }
  }

  void add_body(std::uint32_t slot) {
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
    body_of[slot] = static_cast<std::uint32_t>(bodies.size());
    bodies.push_back(b);
  }

  // Wakes the sleeping islands that an awake or moving body touches (islands are the touching
  // pairs remembered from the last step).
  bool wake_touched() {
    std::vector<std::uint32_t> to_wake;
    for (auto [a, b] : pairs) {
      const bool sa = w.slots[a].sleeping, sb = w.slots[b].sleeping;
      if (sa == sb) continue;
      const std::uint32_t sleeper = sa ? a : b;
      raw.clear();
      const std::size_t m0 = manifolds.size(), p0 = points.size();
      add_body(a);
      add_body(b);
      pair_contacts(a, b);
      bool touch = false;
      for (std::size_t i = m0; i < manifolds.size(); ++i) touch |= manifolds[i].count > 0;
      manifolds.resize(m0);
      points.resize(p0);
      if (touch) to_wake.push_back(sleeper);
    }
    if (to_wake.empty()) return false;
    // Flood over the remembered touching pairs.
    while (!to_wake.empty()) {
      const std::uint32_t s = to_wake.back();
      to_wake.pop_back();
      if (!w.slots[s].sleeping) continue;
      w.wake(s);
      for (std::uint64_t k : w.contacts->touching) {
        const auto a = static_cast<std::uint32_t>(k >> 32), b = static_cast<std::uint32_t>(k);
        const std::uint32_t other = a == s ? b : b == s ? a : kNone;
        if (other != kNone && other < w.slots.size() && w.slots[other].alive &&
            w.slots[other].sleeping) {
          to_wake.push_back(other);
        }
      }
    }
    return true;
  }

  void narrow_phase() {
    body_of.assign(w.slots.size(), kNone);
    bodies.clear();
    if (wake_touched()) broad_phase();
    body_of.assign(w.slots.size(), kNone);
    bodies.clear();
    manifolds.clear();
    points.clear();
    for (std::uint32_t i = 0; i < w.slots.size(); ++i) {
      if (awake_dynamic(i) || (w.slots[i].alive && w.slots[i].kind == ModelKind::Kinematic)) {
        add_body(i);
      }
    }
    for (auto [a, b] : pairs) {
      if (w.slots[a].sleeping || w.slots[b].sleeping) continue;
      pair_contacts(a, b);
    }
    for (std::uint32_t i = 0; i < w.slots.size(); ++i) {
      if (awake_dynamic(i)) static_contacts(i);
    }
  }

  // --- the solver ------------------------------------------------------------------------------

  void prepare() {
    // Warm starting: the cache is sorted by key; look each point up.
    const auto& cache = w.contacts->impulses;
    for (Manifold& m : manifolds) {
      SolverBody& A = bodies[m.a];
      const SolverBody* B = m.b == kNone ? nullptr : &bodies[m.b];
      const float ma = A.inv_mass, mb = B ? B->inv_mass : 0.0f;
      const Mat3 ia = A.inv_inertia, ib = B ? B->inv_inertia : Mat3(0.0f);
      for (std::uint32_t k = m.first; k < m.first + m.count; ++k) {
        ContactPoint& c = points[k];
        jacobians(m, c, c.anchor_a, c.anchor_b, ma, mb, ia, ib);
        c.relative_velocity = relative(m, c, 0);
        auto it = std::lower_bound(
            cache.begin(), cache.end(), c.key,
            [](const CachedImpulse& x, const FeatureKey& key) { return x.key < key; });
        if (it != cache.end() && it->key == c.key) {
          c.normal_impulse = it->normal;
          c.tangent_impulse[0] = glm::dot(it->tangent, m.t1);
          c.tangent_impulse[1] = glm::dot(it->tangent, m.t2);
        }
      }
    }
  }

  // The rows along n, t1, t2 of one point, with lever arms ra, rb from the centres of mass,
  // and their effective masses.
  static void jacobians(const Manifold& m, ContactPoint& c, const Vec3& ra, const Vec3& rb,
                        float ma, float mb, const Mat3& ia, const Mat3& ib) {
    const Vec3 dirs[3] = {m.n, m.t1, m.t2};
    float mass[3];
    for (int d = 0; d < 3; ++d) {
      Jacobian& j = c.j[d];
      j.ra = glm::cross(ra, dirs[d]);
      j.rb = glm::cross(rb, dirs[d]);
      j.ia = ia * j.ra;
      j.ib = ib * j.rb;
      const float kk = ma + mb + glm::dot(j.ra, j.ia) + glm::dot(j.rb, j.ib);
      mass[d] = kk > 0 ? 1.0f / kk : 0.0f;
    }
    c.normal_mass = mass[0];
    c.tangent_mass[0] = mass[1];
    c.tangent_mass[1] = mass[2];
  }

  // A body that turns fast turns its contact points with it: lever arms and the world inverse
  // inertia taken at the step's start would then apply impulses at the wrong places and add
  // energy (a thin plank spinning against a wall). Those are re-evaluated each substep.
  static constexpr float kTurnPerSubstep = 0.02f;  // rad

  void refresh_turning(float h) {
    bool any = false;
    for (SolverBody& b : bodies) {
      b.turning = b.dynamic && glm::length(b.w) * h > kTurnPerSubstep;
      if (!b.turning) continue;
      any = true;
      const Mat3 r = to_matrix(b.q);
      b.inv_inertia = r * w.slots[b.slot].inv_inertia_local * glm::transpose(r);
    }
    if (!any) return;
    for (Manifold& m : manifolds) {
      SolverBody& A = bodies[m.a];
      SolverBody* B = m.b == kNone ? nullptr : &bodies[m.b];
      if (m.sphere_a > 0 || (!A.turning && !(B && B->turning))) continue;
      for (std::uint32_t k = m.first; k < m.first + m.count; ++k) {
        ContactPoint& c = points[k];
        const Vec3 ra = A.lever(c.anchor_a);
        const Vec3 rb = B ? B->lever(c.anchor_b) : Vec3(0.0f);
        jacobians(m, c, ra, rb, A.inv_mass, B ? B->inv_mass : 0.0f, A.inv_inertia,
                  B ? B->inv_inertia : Mat3(0.0f));
      }
    }
  }

  // Two spheres touch along the line of centres at the time they touch, not at the step's
  // start: a glancing pair's normal turns as they approach. Each substep takes it where the
  // spheres will meet within the substep (the time of impact at their current velocities),
  // else where they are. Once the contact has pushed, its normal stays for the rest of the step,
  // restitution included: an impact is one impulse along one normal, not a slide around the
  // other sphere. The friction impulse keeps its world direction.
  void refresh_sphere_normals(float h) {
    for (Manifold& m : manifolds) {
      if (m.sphere_a == 0 || m.count != 1 || points[m.first].max_normal_impulse > 0) continue;
      const SolverBody& A = bodies[m.a];
      const SolverBody& B = bodies[m.b];
      Vec3 d = B.x - A.x;
      const Vec3 u = B.v - A.v;
      const float reach = m.sphere_a + m.sphere_b;
      const float qa = glm::dot(u, u), qb = 2 * glm::dot(d, u), qc = glm::dot(d, d) - reach * reach;
      const float disc = qb * qb - 4 * qa * qc;
      // The linear speculative bound would push a glancing pair early, along a wrong normal.
      m.apart = qc > 0;
      if (qc > 0 && qb < 0 && disc >= 0) {
        const float toi = (-qb - std::sqrt(disc)) / (2 * qa);
        if (toi <= h) d += u * toi, m.apart = false;
      }
      const float len = glm::length(d);
      if (len < 1e-9f) continue;
      ContactPoint& c = points[m.first];
      const Vec3 friction = c.tangent_impulse[0] * m.t1 + c.tangent_impulse[1] * m.t2;
      m.n = d / len;
      tangents(m.n, m.t1, m.t2);
      c.tangent_impulse[0] = glm::dot(friction, m.t1);
      c.tangent_impulse[1] = glm::dot(friction, m.t2);
      c.anchor_a = m.sphere_a * m.n;
      c.anchor_b = -m.sphere_b * m.n;
      jacobians(m, c, c.anchor_a, c.anchor_b, A.inv_mass, B.inv_mass, A.inv_inertia, B.inv_inertia);
    }
  }

  // Bodies with a contact (even a speculative one) this step; the others are in free flight.
  void mark_touched() {
    for (const Manifold& m : manifolds) {
      if (m.count == 0) continue;
      bodies[m.a].touched = true;
      if (m.b != kNone) bodies[m.b].touched = true;
    }
  }

  // Relative velocity of B against A at the point along direction d (0 = n, 1 = t1, 2 = t2).
  float relative(const Manifold& m, const ContactPoint& c, int d) const {
    const Vec3& dir = d == 0 ? m.n : d == 1 ? m.t1 : m.t2;
    const SolverBody& A = bodies[m.a];
    float v = -glm::dot(A.v, dir) - glm::dot(A.w, c.j[d].ra);
    if (m.b != kNone) {
      const SolverBody& B = bodies[m.b];
      v += glm::dot(B.v, dir) + glm::dot(B.w, c.j[d].rb);
    }
    return v;
  }

  // Impulses l[0] n + l[1] t1 + l[2] t2 on B, and their opposite on A.
  void apply(const Manifold& m, const ContactPoint& c, float ln, float l1, float l2) {
    const Vec3 p = ln * m.n + l1 * m.t1 + l2 * m.t2;
    SolverBody& A = bodies[m.a];
    A.v -= A.inv_mass * p;
    A.w -= ln * c.j[0].ia + l1 * c.j[1].ia + l2 * c.j[2].ia;
    if (m.b != kNone) {
      SolverBody& B = bodies[m.b];
      B.v += B.inv_mass * p;
      B.w += ln * c.j[0].ib + l1 * c.j[1].ib + l2 * c.j[2].ib;
    }
  }

  void warm_start() {
    for (Manifold& m : manifolds) {
      if (m.apart) continue;
      for (std::uint32_t k = m.first; k < m.first + m.count; ++k) {
        const ContactPoint& c = points[k];
        apply(m, c, c.normal_impulse, c.tangent_impulse[0], c.tangent_impulse[1]);
      }
    }
  }

  float separation(const Manifold& m, const ContactPoint& c) const {
    const SolverBody& A = bodies[m.a];
    if (m.sphere_a > 0) return glm::distance(A.x, bodies[m.b].x) - m.sphere_a - m.sphere_b;
    const Vec3 pa = A.x + A.lever(c.anchor_a);
    Vec3 pb;
    if (m.b == kNone) {
      pb = A.x0 + c.anchor_a;  // the stationary side stays where it was
    } else {
      const SolverBody& B = bodies[m.b];
      pb = B.x + B.lever(c.anchor_b);
    }
    return glm::dot(pb - pa, m.n) + c.base_separation;
  }

  void solve(float h, bool use_bias) {
    const float hz = std::min(w.def.contact_hertz, 0.25f / h);
    const float omega = 2 * kPi * hz, zeta = w.def.contact_damping;
    const float a1 = 2 * zeta + h * omega, a2 = h * omega * a1, a3 = 1 / (1 + a2);
    const float bias_rate = omega / a1, mass_scale = a2 * a3, impulse_scale = a3;
    for (Manifold& m : manifolds) {
      if (m.apart) continue;
      for (std::uint32_t k = m.first; k < m.first + m.count; ++k) {
        ContactPoint& c = points[k];
        const float s = separation(m, c);
        float bias = 0, ms = 1, is = 0;
        if (s > 0) {
          bias = s / h;  // speculative: may close the gap, not more
        } else if (use_bias) {
          bias = std::max(bias_rate * s, -w.def.max_push_speed);
          ms = mass_scale;
          is = impulse_scale;
        }
        const float vn = relative(m, c, 0);
        // Until the contact first pushes, remember the approach speed: restitution bounces
        // with the speed at impact, not the speed at the start of the step.
        if (use_bias && c.max_normal_impulse == 0) c.relative_velocity = vn;
        float impulse = -c.normal_mass * ms * (vn + bias) - is * c.normal_impulse;
        const float next = std::max(c.normal_impulse + impulse, 0.0f);
        impulse = next - c.normal_impulse;
        c.normal_impulse = next;
        c.max_normal_impulse = std::max(c.max_normal_impulse, impulse);
        apply(m, c, impulse, 0, 0);
      }
      for (std::uint32_t k = m.first; k < m.first + m.count; ++k) {
        ContactPoint& c = points[k];
        const float limit = m.friction * c.normal_impulse;
        float l1 = c.tangent_impulse[0] - c.tangent_mass[0] * relative(m, c, 1);
        float l2 = c.tangent_impulse[1] - c.tangent_mass[1] * relative(m, c, 2);
        const float len = std::sqrt(l1 * l1 + l2 * l2);
        if (len > limit && len > 0) {  // Coulomb's cone
          l1 *= limit / len;
          l2 *= limit / len;
        }
        const float d1 = l1 - c.tangent_impulse[0], d2 = l2 - c.tangent_impulse[1];
        c.tangent_impulse[0] = l1;
        c.tangent_impulse[1] = l2;
        apply(m, c, 0, d1, d2);
      }
    }
  }

  void restitution() {
    for (Manifold& m : manifolds) {
      if (m.restitution == 0) continue;
      for (std::uint32_t k = m.first; k < m.first + m.count; ++k) {
        ContactPoint& c = points[k];
        if (c.relative_velocity > -w.def.restitution_threshold || c.max_normal_impulse == 0) {
          continue;
        }
        const float vn = relative(m, c, 0);
        float impulse = -c.normal_mass * (vn + m.restitution * c.relative_velocity);
        const float next = std::max(c.normal_impulse + impulse, 0.0f);
        impulse = next - c.normal_impulse;
        c.normal_impulse = next;
        apply(m, c, impulse, 0, 0);
      }
    }
  }

  void drive_held(float h) {
    for (std::uint32_t i = 0; i < w.slots.size(); ++i) {
      const Slot& hand = w.slots[i];
      if (!hand.alive || hand.holding == kNone || body_of[i] == kNone) continue;
      const std::uint32_t bi = body_of[hand.holding];
      if (bi == kNone) continue;
      const SolverBody& H = bodies[body_of[i]];
      SolverBody& B = bodies[bi];
      // Where the hand carries the body by the end of this substep.
      const Vec3 hx = H.x + H.v * h;
      Quat hq = H.q;
      integrate_rotation(hq, H.w, h);
      const Pose hand_pose{hq, hx - rotate(hq, w.slots[i].com_local)};
      const Pose target = hand_pose * hand.hold_offset;
      const Vec3 tx = target.apply(w.slots[hand.holding].com_local);
      Vec3 v = (tx - B.x) / h;
      const float speed = glm::length(v);
      if (speed > 20.0f) v *= 20.0f / speed;
      Quat dq = target.q * conjugate(B.q);
      if (dq.a < 0) dq = -dq;
      const AxisAngle aa = to_axis_angle(dq);
      Vec3 om = aa.axis_defined ? aa.axis * (aa.angle / h) : Vec3(0.0f);
      const float spin = glm::length(om);
      if (spin > 30.0f) om *= 30.0f / spin;
      B.v = v;
      B.w = om;
    }
  }

  // normalize((1, h w / 2) q): the Cayley map, the rotation that matches the implicit midpoint
  // rule of gyroscopic() exactly (a free body's world angular momentum stays put).
  static void integrate_rotation(Quat& q, const Vec3& om, float h) {
    const Quat dq = Quat{0, om.x, om.y, om.z} * q;
    q = normalize_fast({q.a + 0.5f * h * dq.a, q.b + 0.5f * h * dq.b, q.c + 0.5f * h * dq.c,
                        q.d + 0.5f * h * dq.d});
  }

  // The gyroscopic term -w x (I w), implicit: Euler's equations in the body frame by the
  // implicit midpoint rule, I (w1 - w0) = -h wm x (I wm) with wm = (w0 + w1) / 2 (three Newton
  // steps; Bullet and Jolt take one backward-Euler step, which bleeds energy). The rule keeps
  // the free body's rotational energy and |L| exactly, and it is the Cayley rotation by wm
  // (integrate_rotation's update) that keeps L fixed as a world vector too. So the rotation
  // uses wm (turn_offset carries it past the solver's change), and the new velocity is stored
  // in the world at the rotation the body will have. A last rescale keeps rounding from ever
  // adding energy. A spin about the intermediate axis flips (Dzhanibekov), the others hold.
  static void gyroscopic(SolverBody& b, float h) {
    b.turn_offset = Vec3(0.0f);
    if (glm::dot(b.w, b.w) < 1e-8f) return;
    const Mat3 r0 = to_matrix(b.q);
    const Vec3 w0 = glm::transpose(r0) * b.w;
    const Mat3& inertia = b.inertia_local;
    Vec3 w1 = w0;
    for (int k = 0; k < 3; ++k) {
      const Vec3 wm = 0.5f * (w0 + w1);
      const Vec3 iwm = inertia * wm;
      const Vec3 f = inertia * (w1 - w0) + h * glm::cross(wm, iwm);
      const Mat3 jac = inertia + (0.5f * h) * (skew(wm) * inertia - skew(iwm));
      w1 -= glm::inverse(jac) * f;
    }
    const float e0 = glm::dot(w0, inertia * w0), e1 = glm::dot(w1, inertia * w1);
    if (e1 > e0 && e1 > 0) w1 *= std::sqrt(e0 / e1);
    const Vec3 turn = r0 * (0.5f * (w0 + w1));  // world frame
    Quat q1 = b.q;
    integrate_rotation(q1, turn, h);
    b.w = rotate(q1, w1);
    b.turn_offset = turn - b.w;
  }

  // skew(a) b = a x b.
  static Mat3 skew(const Vec3& a) {
    return Mat3(Vec3(0, a.z, -a.y), Vec3(-a.z, 0, a.x), Vec3(a.y, -a.x, 0));
  }

  void integrate_velocities(float h) {
    const Vec3 g = w.def.gravity;
    for (SolverBody& b : bodies) {
      if (!b.dynamic) continue;
      b.v += g * h;
      if (w.slots[b.slot].held_by == kNone) gyroscopic(b, h);
    }
  }

  void integrate_positions(float h) {
    const Vec3 g = w.def.gravity;
    const float vmax = w.def.max_linear_speed;
    for (SolverBody& b : bodies) {
      b.x_sub = b.x;
      b.q_sub = b.q;
      if (b.dynamic) {
        const float speed = glm::length(b.v);
        if (speed > vmax) b.v *= vmax / speed;
        const float spin = glm::length(b.w);
        if (spin > kMaxAngularSpeed) b.w *= kMaxAngularSpeed / spin;
      }
      // A body that touches nothing integrates gravity exactly (x += v0 h + g h^2 / 2), so free
      // flight follows the parabola; touching bodies use semi-implicit Euler, as the solver.
      const bool free = b.dynamic && !b.touched && w.slots[b.slot].held_by == kNone;
      b.x += (free ? b.v - 0.5f * h * g : b.v) * h;
      integrate_rotation(b.q, b.w + b.turn_offset, h);
      b.dq = b.q * conjugate(b.q0);
    }
  }

  // --- continuous collision ----------------------------------------------------------------
  // After each substep's integration, each fast body's hull points travel chords from the
  // substep's start pose to its end pose (the rotation included, so a spinning plank's ends
  // are swept too). The earliest chord that enters a front face puts the body back to just
  // before that time, and an impulse at the hit point (restitution at most, no friction)
  // removes the approach: no energy is added. Chords that end less than a slop deep are left to
  // the contact solver (resting and sliding contacts). Spheres are caught by their speculative
  // contact, which is exact for them.

  struct Sweep {
    float t = 2;        // fraction of the substep at the hit
    Vec3 point{0.0f};   // world, at the hit
    Vec3 normal{0.0f};  // world, unit, out of the struck surface
    int count = 0;      // points summed into `point`
  };
  static constexpr float kSameTime = 0.05f;  // of a substep

  Pose pose_of(const SolverBody& b, const Vec3& x, const Quat& q) const {
    return Pose{q, x - rotate(q, w.slots[b.slot].com_local)};
  }

  // How far any point of the body moved since the step's start (an upper bound).
  float travel(const SolverBody& b) const {
    const Quat dq = b.dq.a < 0 ? -b.dq : b.dq;
    const float turn = 2 * std::acos(std::min(1.0f, dq.a));
    return glm::length(b.x - b.x0) + turn * w.meshes[w.slots[b.slot].mesh.slot()].radius;
  }

  bool fast(const SolverBody& b) const {
    return b.dynamic && w.slots[b.slot].held_by == kNone && travel(b) > kLinearSlop;
  }
  bool is_sphere(const SolverBody& b) const {
    return w.meshes[w.slots[b.slot].mesh.slot()].shape == ShapeKind::Sphere;
  }

  // Each point's chord from the step's start (pose p0) to the substep's end (p1), all in the
  // frame of `scene`. A chord that enters a front face and ends more than a slop behind it
  // has gone too deep for the contact solver (which may push it out of the far side of a thin
  // wall): the earliest fraction of this substep (from pose ps) at which the point is 1 mm
  // short of that face goes into `best`, with the face's normal and the point there.
  static void sweep_points(RTCScene scene, const std::vector<Vec3>& pts, const Pose& p0,
                           const Pose& ps, const Pose& p1, Sweep& best, std::uint32_t& geom) {
    RTCIntersectContext ctx;
    rtcInitIntersectContext(&ctx);
    for (const Vec3& pt : pts) {
      const Vec3 a = p0.apply(pt), e = p1.apply(pt);
      const Vec3 d = e - a;
      const float len = glm::length(d);
      if (len < kLinearSlop) continue;
      RTCRayHit rh;
      rh.ray.org_x = a.x, rh.ray.org_y = a.y, rh.ray.org_z = a.z;
      rh.ray.dir_x = d.x / len, rh.ray.dir_y = d.y / len, rh.ray.dir_z = d.z / len;
      rh.ray.tnear = 0;
      rh.ray.tfar = len;
      rh.ray.time = 0;
      rh.ray.mask = 0xffffffffu;
      rh.ray.id = 0;
      rh.ray.flags = 0;
      rh.hit.geomID = RTC_INVALID_GEOMETRY_ID;
      rh.hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
      rtcIntersect1(scene, &ctx, &rh);
      if (rh.hit.geomID == RTC_INVALID_GEOMETRY_ID) continue;
      const Vec3 ng(rh.hit.Ng_x, rh.hit.Ng_y, rh.hit.Ng_z);  // the front (CCW) side
      const float nl = glm::length(ng);
      if (nl < 1e-12f || glm::dot(ng, d) >= 0) continue;  // leaving, or along the face
      const Vec3 n = ng / nl;
      const Vec3 on_face = a + d * (rh.ray.tfar / len);
      const Vec3 from = ps.apply(pt);
      const float depth_end = glm::dot(on_face - e, n), depth_from = glm::dot(on_face - from, n);
      if (depth_end <= kLinearSlop || depth_end <= depth_from) continue;
      const float target = std::max(depth_from, -0.001f);
      const float t = std::clamp((target - depth_from) / (depth_end - depth_from), 0.0f, 1.0f);
      const Vec3 at = from + (e - from) * t;
      // Points that reach the same face at about the same time (a face or an edge landing
      // flat) share the impact: its impulse goes through their centre, not one corner.
      if (t < best.t - kSameTime || (t < best.t + kSameTime && glm::dot(n, best.normal) < 0.99f)) {
        best.t = t;
        best.point = at;
        best.normal = n;
        best.count = 1;
        geom = rh.hit.geomID;
      } else if (t < best.t + kSameTime) {
        best.t = std::min(best.t, t);
        best.point += at;
        ++best.count;
      }
    }
  }

  // Both chords of each point: from the step's start (a point creeping in over several
  // substeps) and from the substep's start (a fast turn's arc, which the long chord cuts).
  static void sweep_chords(RTCScene scene, const std::vector<Vec3>& pts, const Pose& p0,
                           const Pose& ps, const Pose& p1, Sweep& best, std::uint32_t& geom) {
    sweep_points(scene, pts, p0, ps, p1, best, geom);
    sweep_points(scene, pts, ps, ps, p1, best, geom);
    if (best.count > 1) best.point /= static_cast<float>(best.count);
  }

  static void rewind(SolverBody& b, float t) {
    if (!b.dynamic) return;  // a kinematic body goes where it is sent
    b.x = b.x_sub + (b.x - b.x_sub) * t;
    b.q = nlerp(b.q_sub, b.q, t);
    b.dq = b.q * conjugate(b.q0);
  }

  // The impulse along n (from A into B; B null: stationary) that stops the approach at p, or
  // bounces it back with restitution e.
  static void impact(SolverBody& a, SolverBody* b, const Vec3& p, const Vec3& n, float e,
                     float threshold) {
    const Vec3 ra = p - a.x;
    Vec3 vrel = -(a.v + glm::cross(a.w, ra));
    Vec3 rb(0.0f);
    if (b) {
      rb = p - b->x;
      vrel += b->v + glm::cross(b->w, rb);
    }
    const float vn = glm::dot(vrel, n);  // < 0: approaching
    if (vn >= 0) return;
    const Vec3 ja = glm::cross(ra, n);
    const Vec3 ia = a.inv_inertia * ja;
    float k = a.inv_mass + glm::dot(ja, ia);
    Vec3 jb(0.0f), ib(0.0f);
    if (b) {
      jb = glm::cross(rb, n);
      ib = b->inv_inertia * jb;
      k += b->inv_mass + glm::dot(jb, ib);
    }
    if (k <= 0) return;
    const float bounce = vn < -threshold ? e : 0.0f;
    const float j = -(1 + bounce) * vn / k;
    a.v -= a.inv_mass * j * n;
    a.w -= j * ia;
    if (b) {
      b->v += b->inv_mass * j * n;
      b->w += j * ib;
    }
  }

  void sweep_static(SolverBody& b) {
    const Slot& s = w.slots[b.slot];
    const MeshData& m = w.meshes[s.mesh.slot()];
    Sweep hit;
    std::uint32_t geom = 0;
    sweep_chords(w.static_scene, m.points, pose_of(b, b.x0, b.q0), pose_of(b, b.x_sub, b.q_sub),
                 pose_of(b, b.x, b.q), hit, geom);
    if (hit.t > 1) return;
    rewind(b, hit.t);
    const Material& other = w.slots[w.static_geom_to_slot[geom]].material;
    // The normal points out of the struck surface, so from it (B) to the body (A): flip.
    impact(b, nullptr, hit.point, -hit.normal, std::max(s.material.restitution, other.restitution),
           w.def.restitution_threshold);
  }

  // A's points swept through B's mesh and B's through A's, in the other's frame.
  void sweep_pair(SolverBody& a, SolverBody& b) {
    const MeshData& ma = w.meshes[w.slots[a.slot].mesh.slot()];
    const MeshData& mb = w.meshes[w.slots[b.slot].mesh.slot()];
    const Pose a0 = pose_of(a, a.x0, a.q0), as = pose_of(a, a.x_sub, a.q_sub);
    const Pose a1 = pose_of(a, a.x, a.q);
    const Pose b0 = pose_of(b, b.x0, b.q0), bs = pose_of(b, b.x_sub, b.q_sub);
    const Pose b1 = pose_of(b, b.x, b.q);
    Sweep in_b, in_a;
    std::uint32_t geom = 0;
    sweep_chords(mb.blas, ma.points, b0.inverse() * a0, bs.inverse() * as, b1.inverse() * a1, in_b,
                 geom);
    sweep_chords(ma.blas, mb.points, a0.inverse() * b0, as.inverse() * bs, a1.inverse() * b1, in_a,
                 geom);
    const bool b_struck = in_b.t <= in_a.t;
    const Sweep& hit = b_struck ? in_b : in_a;
    if (hit.t > 1) return;
    // The hit in the struck body's frame at the hit time, then in the world.
    const float t = hit.t;
    const Pose struck = b_struck
                            ? pose_of(b, b.x_sub + (b.x - b.x_sub) * t, nlerp(b.q_sub, b.q, t))
                            : pose_of(a, a.x_sub + (a.x - a.x_sub) * t, nlerp(a.q_sub, a.q, t));
    const Vec3 p = struck.apply(hit.point);
    const Vec3 n_out = struck.apply_direction(hit.normal);  // out of the struck body
    rewind(a, t);
    rewind(b, t);
    const float e =
        std::max(w.slots[a.slot].material.restitution, w.slots[b.slot].material.restitution);
    // impact() wants the normal from A into B.
    impact(a, &b, p, b_struck ? -n_out : n_out, e, w.def.restitution_threshold);
  }

  // Only what can be reached this step is swept: the narrow phase's speculative contacts
  // already reach as far as a body can travel in the step (rotation included), so a body with
  // no contact on stationary geometry, or a pair without a manifold, has nothing to hit.
  void sweep() {
    if (w.static_scene && !w.static_geom_to_slot.empty()) {
      for (SolverBody& b : bodies) {
        if (b.near_static && fast(b) && !is_sphere(b)) sweep_static(b);
      }
    }
    for (const Manifold& m : manifolds) {
      if (m.b == kNone || m.count == 0) continue;
      SolverBody& a = bodies[m.a];
      SolverBody& b = bodies[m.b];
      if ((!fast(a) && !fast(b)) || (is_sphere(a) && is_sphere(b))) continue;
      sweep_pair(a, b);
    }
  }

  void store_and_events() {
    ContactCache& cache = *w.contacts;
    cache.impulses.clear();
    std::vector<std::uint64_t> touching;
    for (const Manifold& m : manifolds) {
      for (std::uint32_t k = m.first; k < m.first + m.count; ++k) {
        const ContactPoint& c = points[k];
        cache.impulses.push_back(
            {c.key, c.normal_impulse, c.tangent_impulse[0] * m.t1 + c.tangent_impulse[1] * m.t2});
      }
      if (m.touching) {
        touching.push_back(pair_key(std::min(m.slot_a, m.slot_b), std::max(m.slot_a, m.slot_b)));
      }
    }
    std::sort(cache.impulses.begin(), cache.impulses.end(),
              [](const CachedImpulse& x, const CachedImpulse& y) { return x.key < y.key; });
    std::sort(touching.begin(), touching.end());
    touching.erase(std::unique(touching.begin(), touching.end()), touching.end());
    // Pairs of sleeping bodies keep touching while they sleep.
    for (std::uint64_t k : cache.touching) {
      const auto a = static_cast<std::uint32_t>(k >> 32), b = static_cast<std::uint32_t>(k);
      const bool keep = a < w.slots.size() && b < w.slots.size() && w.slots[a].alive &&
                        w.slots[b].alive &&
                        (w.slots[a].sleeping || w.slots[a].kind == ModelKind::Stationary) &&
                        (w.slots[b].sleeping || w.slots[b].kind == ModelKind::Stationary);
      if (keep) touching.push_back(k);
    }
    std::sort(touching.begin(), touching.end());
    touching.erase(std::unique(touching.begin(), touching.end()), touching.end());
    auto event = [this](std::uint64_t k) {
      return ContactEvent{w.id_of(static_cast<std::uint32_t>(k >> 32)),
                          w.id_of(static_cast<std::uint32_t>(k))};
    };
    std::vector<std::uint64_t> diff;
    std::set_difference(touching.begin(), touching.end(), cache.touching.begin(),
                        cache.touching.end(), std::back_inserter(diff));
    for (std::uint64_t k : diff) w.begun.push_back(event(k));
    diff.clear();
    std::set_difference(cache.touching.begin(), cache.touching.end(), touching.begin(),
                        touching.end(), std::back_inserter(diff));
    for (std::uint64_t k : diff) {
      const auto a = static_cast<std::uint32_t>(k >> 32), b = static_cast<std::uint32_t>(k);
      if (a < w.slots.size() && b < w.slots.size() && w.slots[a].alive && w.slots[b].alive) {
        w.ended.push_back(event(k));
      }
    }
    cache.touching = std::move(touching);
  }

  void write_back() {
    for (const SolverBody& b : bodies) {
      Slot& s = w.slots[b.slot];
      BodyState& st = w.states[b.slot];
      Pose next{b.q, b.x - rotate(b.q, s.com_local)};
      if (s.kind == ModelKind::Kinematic && s.has_target) {
        next = s.target;  // exactly where it was sent
        s.has_target = false;
      }
      const bool moved = !(next.p == st.pose.p && next.q == st.pose.q);
      st.pose = next;
      st.v = b.v;
      st.w = b.w;
      if (s.kind == ModelKind::Kinematic && !moved) st.v = Vec3(0.0f), st.w = Vec3(0.0f);
      if (moved) {
        s.moved_since_commit = true;
        w.moved.push_back(w.id_of(b.slot));
      }
    }
  }

  // Islands of touching dynamic bodies fall asleep together once all of them have been slow
  // for sleep_time; one held or fast body, or a moving kinematic one, keeps its island awake.
  void sleep() {
    const std::size_t n = bodies.size();
    std::vector<std::uint32_t> parent(n);
    std::iota(parent.begin(), parent.end(), 0u);
    auto root = [&parent](std::uint32_t x) {
      while (parent[x] != x) x = parent[x] = parent[parent[x]];
      return x;
    };
    std::vector<std::uint8_t> keep_awake(n, 0);
    for (const Manifold& m : manifolds) {
      if (!m.touching || m.b == kNone) continue;
      const bool da = bodies[m.a].dynamic, db = bodies[m.b].dynamic;
      if (da && db) {
        parent[root(m.a)] = root(m.b);
      } else if (da && !db && moving_kinematic(bodies[m.b].slot)) {
        keep_awake[m.a] = 1;
      } else if (db && !da && moving_kinematic(bodies[m.a].slot)) {
        keep_awake[m.b] = 1;
      }
    }
    std::vector<float> island_min(n, 1e30f);
    for (std::uint32_t i = 0; i < n; ++i) {
      SolverBody& b = bodies[i];
      if (!b.dynamic) continue;
      Slot& s = w.slots[b.slot];
      const BodyState& st = w.states[b.slot];
      const bool slow =
          glm::length(st.v) < w.def.sleep_linear && glm::length(st.w) < w.def.sleep_angular;
      s.sleep_timer = slow && !keep_awake[i] && s.held_by == kNone ? s.sleep_timer + dt : 0.0f;
      island_min[root(i)] = std::min(island_min[root(i)], s.sleep_timer);
    }
    for (std::uint32_t i = 0; i < n; ++i) {
      SolverBody& b = bodies[i];
      if (!b.dynamic || island_min[root(i)] < w.def.sleep_time) continue;
      Slot& s = w.slots[b.slot];
      s.sleeping = true;
      w.states[b.slot].v = Vec3(0.0f);
      w.states[b.slot].w = Vec3(0.0f);
      w.slept.push_back(w.id_of(b.slot));
    }
  }
};

}  // namespace

void World::Impl::dynamics_init() {
  scratch.reset(new DynamicsScratch);
}

void World::Impl::dynamics_step(float dt) {
  Step st(*this, dt);
  const double t0 = st.clock();
  st.kinematic_velocities();
  const double t1 = st.clock();
  if (static_dirty || top_dirty) embree_commit();  // models added since the last step
  const double t2 = st.clock();
  st.broad_phase();
  const double t3 = st.clock();
  st.narrow_phase();
  const double t4 = st.clock();

  const int substeps = std::max(1, def.substeps);
  const float h = dt / static_cast<float>(substeps);
  st.prepare();
  st.mark_touched();
  for (int i = 0; i < substeps; ++i) {
    st.integrate_velocities(h);
    st.drive_held(h);
    st.refresh_sphere_normals(h);
    st.refresh_turning(h);
    st.warm_start();
    for (int k = 0; k < std::max(1, def.solve_iterations); ++k) st.solve(h, true);
    st.integrate_positions(h);
    st.sweep();
    for (int k = 0; k < def.relax_iterations; ++k) st.solve(h, false);
  }
  st.restitution();
  const double t5 = st.clock();
  st.write_back();
  st.store_and_events();
  st.sleep();
  const double t6 = st.clock();
  embree_commit();
  const double t7 = st.clock();

  profile.integrate = t1 - t0;
  profile.broadphase = t3 - t2;
  profile.narrowphase = t4 - t3;
  profile.solve = t5 - t4;
  profile.sleep = t6 - t5;
  profile.commit = (t2 - t1) + (t7 - t6);
  profile.total = t7 - t0;
}

}  // namespace vw
