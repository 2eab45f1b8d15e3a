// Continuous collision: hull points swept through stationary and dynamic geometry each substep
// (rotation included), time of impact and an impulse that never adds energy.
#include <optional>

#include "step.hpp"

namespace vw::dyn {

// of a substep

Pose Step::pose_of(const SolverBody& b, const Vec3& x, const Quat& q) const {
  return Pose{q, x - rotate(q, w.slots[b.slot].com_local)};
}

// How far any point of the body moved by the rotation since the step's start (an upper
// bound), kept with the body whenever its rotation changes.

void Step::update_turn(SolverBody& b) {
  const Quat dq = b.dq.a < 0 ? -b.dq : b.dq;
  b.turned = 2 * std::acos(std::min(1.0f, dq.a)) * b.radius;
}

float Step::travel(const SolverBody& b) const {
  return glm::length(b.x - b.x0) + turn_reach(b);
}

bool Step::fast(const SolverBody& b) const {
  return b.dynamic && w.slots[b.slot].held_by == kNone && travel(b) > kLinearSlop;
}

bool Step::is_sphere(const SolverBody& b) const {
  return w.meshes[w.slots[b.slot].mesh.slot()].shape == ShapeKind::Sphere;
}

// The first front face that the segment from a along the unit direction d enters within len:
// its distance along d, its outward normal and (Embree) its geometry. A segment that starts
// inside meets only back faces: no hit. Convex meshes and spheres are met analytically (their
// planes, the true sphere that the contacts use), other meshes by an Embree ray.

bool Step::Surface::enter(const Vec3& a, const Vec3& d, float len, float& s, Vec3& n,
                          std::uint32_t& geom) const {
  if (mesh && mesh->shape == ShapeKind::Sphere) {
    const Vec3 m = a - mesh->com;
    const float b = glm::dot(m, d), c = glm::dot(m, m) - mesh->radius * mesh->radius;
    if (c <= 0 || b >= 0) return false;
    const float disc = b * b - c;
    if (disc < 0) return false;
    s = -b - std::sqrt(disc);
    if (s > len) return false;
    n = (m + d * s) / mesh->radius;
    return true;
  }
  if (mesh && mesh->shape == ShapeKind::Convex && !mesh->planes.empty()) {
    float t_in = -1, t_out = len;
    const Vec4* face = nullptr;
    for (const Vec4& p : mesh->planes) {
      const Vec3 pn(p);
      const float dist = glm::dot(pn, a) + p.w, dn = glm::dot(pn, d);
      if (dn == 0) {
        if (dist > 0) return false;  // outside this face and parallel to it
        continue;
      }
      const float t = -dist / dn;
      if (dn < 0) {
        if (t > t_in) t_in = t, face = &p;
      } else if (t < t_out) {
        t_out = t;
      }
      if (t_in > t_out) return false;
    }
    if (!face || t_in < 0) return false;  // starts inside
    s = t_in;
    n = Vec3(*face);
    return true;
  }
  const RTCRayHit rh = first_hit(scene, a, d, len);
  if (rh.hit.geomID == RTC_INVALID_GEOMETRY_ID) return false;
  const Vec3 ng(rh.hit.Ng_x, rh.hit.Ng_y, rh.hit.Ng_z);  // the front (CCW) side
  const float nl = glm::length(ng);
  if (nl < 1e-12f || glm::dot(ng, d) >= 0) return false;  // leaving, or along the face
  s = rh.ray.tfar;
  n = ng / nl;
  geom = rh.hit.geomID;
  return true;
}

bool Step::Surface::inside(const Vec3& p) const {
  if (mesh->shape == ShapeKind::Sphere) {
    const Vec3 d = p - mesh->com;
    return glm::dot(d, d) < mesh->radius * mesh->radius;
  }
  const Vec3 d = p - mesh->com;
  if (glm::dot(d, d) > mesh->radius * mesh->radius) return false;  // outside the bound
  for (const Vec4& plane : mesh->planes) {
    if (glm::dot(Vec3(plane), p) + plane.w >= 0) return false;
  }
  return true;
}

// The longest chord of a point at most `reach` from the frame's origin, moved by `from` to
// `to`: the translation plus the chord of the turn, 2 sin(angle / 2) = 2 |vector part|.

float Step::chord_bound(const Pose& from, const Pose& to, float reach) {
  const Quat turn = to.q * conjugate(from.q);
  return glm::length(to.p - from.p) +
         2 * std::sqrt(turn.b * turn.b + turn.c * turn.c + turn.d * turn.d) * reach;
}

namespace {

// A pose as a matrix, for transforming many points.
struct Frame {
  Mat3 r;
  Vec3 p;
  explicit Frame(const Pose& pose) : r(to_matrix(pose.q)), p(pose.p) {}
  Vec3 apply(const Vec3& x) const { return r * x + p; }
};

}  // namespace

// Each point's chords to the substep's end (pose p1), all in the surface's frame: from the
// step's start (p0: a point creeping in over several substeps) and from the substep's start
// (ps: a fast turn's arc, which the long chord cuts; in the first substep they are one chord).
// A chord that enters a front face and ends more than a slop deep behind it has gone too deep
// for the contact solver (which may push it out of the far side of a thin wall): the earliest
// fraction of this substep (from pose ps) at which the point is 1 mm short of that face goes
// into `best`, with the face's normal and the point there.
// Given the points' reach from their frame's origin and a sphere or convex surface: when no
// chord can be as long as the surface's thinnest width, a point that ends outside it has not
// passed through it (at most cut a corner, and the contacts see it there), so only the points
// that end inside it are swept.

void Step::sweep_chords(const Surface& surface, const std::vector<Vec3>& pts, const Pose& p0,
                        const Pose& ps, const Pose& p1, Sweep& best, std::uint32_t& geom,
                        float reach) {
  const Frame f1(p1);
  std::optional<Frame> f0, fs;  // made for the first point swept (most pairs sweep none)
  const bool one_chord = p0.p == ps.p && p0.q == ps.q;
  const bool solid =
      surface.mesh && (surface.mesh->shape == ShapeKind::Sphere ||
                       (surface.mesh->shape == ShapeKind::Convex && !surface.mesh->planes.empty()));
  const bool ends_inside_only =
      solid && reach >= 0 &&
      std::max(chord_bound(p0, p1, reach), chord_bound(ps, p1, reach)) < surface.mesh->min_width;
  // inside()'s first test, here: most points end outside the surface's bounding sphere.
  const Vec3 centre = surface.mesh ? surface.mesh->com : Vec3(0.0f);
  const float bound2 = surface.mesh ? surface.mesh->radius * surface.mesh->radius : 0.0f;
  for (const Vec3& pt : pts) {
    const Vec3 e = f1.apply(pt);
    if (ends_inside_only) {
      const Vec3 d = e - centre;
      if (glm::dot(d, d) > bound2 || !surface.inside(e)) continue;
    }
    if (!fs) fs.emplace(ps), f0.emplace(p0);
    const Vec3 from = fs->apply(pt);
    int inside = -1;  // -1: not looked at; 0: e is not inside; 1: inside behind face `exit`
    RawPoint exit;
    std::uint32_t exit_geom = 0;
    for (int chord = one_chord ? 1 : 0; chord < 2; ++chord) {
      const Vec3 start = chord == 0 ? f0->apply(pt) : from;
      const Vec3 d = e - start;
      const float len = glm::length(d);
      if (len < kLinearSlop) continue;
      // A point the contacts left up to a slop deep in a face meets only back faces from
      // there, and would go on through a thin wall: a chord that meets no front face is
      // looked at again from kChordLead back along it, which meets that face's front when
      // the point moves into the face.
      const Vec3 dir = d / len;
      Vec3 a = start;
      float s = 0;
      Vec3 n(0.0f);
      std::uint32_t struck = 0;
      Vec3 on_face;
      if (surface.enter(a, dir, len, s, n, struck)) {
        on_face = a + dir * s;
      } else if (a = start - dir * kChordLead;
                 surface.enter(a, dir, len + kChordLead, s, n, struck)) {
        on_face = a + dir * s;
      } else {
        // Sliding in along the face rather than into it, neither chord meets its front: a
        // point that ends inside the stationary geometry is measured against the face between
        // it and the body's centre.
        if (inside < 0) {
          inside = surface.centre && !surface.mesh &&
                   face_toward(surface.scene, e, *surface.centre, exit, exit_geom);
        }
        if (inside == 0) continue;
        on_face = exit.pb;
        n = -exit.n;
        struck = exit_geom;
      }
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
        geom = struck;
      } else if (t < best.t + kSameTime) {
        best.t = std::min(best.t, t);
        best.point += at;
        ++best.count;
      }
    }
  }
  if (best.count > 1) best.point /= static_cast<float>(best.count);
}

void Step::rewind(SolverBody& b, float t) const {
  if (!b.dynamic) return;  // a kinematic body goes where it is sent
  b.x = b.x_sub + (b.x - b.x_sub) * t;
  b.q = nlerp(b.q_sub, b.q, t);
  b.dq = b.q * conjugate(b.q0);
  b.turn = to_matrix(b.dq);
  update_turn(b);
  // The impact's impulse turns the body about its inertia there, not at the step's start (a
  // fast-turning plank would gain energy at a wall).
  const Mat3 r = to_matrix(b.q);
  b.inv_inertia = r * w.slots[b.slot].inv_inertia_local * glm::transpose(r);
}

// The impulse along n (from A into B; B null: stationary) that stops the approach at p, or
// bounces it back with restitution e.

void Step::impact(SolverBody& a, SolverBody* b, const Vec3& p, const Vec3& n, float e,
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

void Step::sweep_static(SolverBody& b) {
  const Slot& s = w.slots[b.slot];
  const MeshData& m = w.meshes[s.mesh.slot()];
  Sweep hit;
  std::uint32_t geom = 0;
  sweep_chords(Surface{w.static_scene, nullptr, &b.x}, m.points, pose_of(b, b.x0, b.q0),
               pose_of(b, b.x_sub, b.q_sub), pose_of(b, b.x, b.q), hit, geom);
  if (hit.t > 1) return;
  rewind(b, hit.t);
  const Material& other = w.slots[w.static_geom_to_slot[geom]].material;
  // The normal points out of the struck surface, so from it (B) to the body (A): flip.
  impact(b, nullptr, hit.point, -hit.normal, std::max(s.material.restitution, other.restitution),
         w.def.restitution_threshold);
}

// A's points swept through B's mesh and B's through A's, in the other's frame.

void Step::sweep_pair(SolverBody& a, SolverBody& b) {
  const MeshData& ma = w.meshes[w.slots[a.slot].mesh.slot()];
  const MeshData& mb = w.meshes[w.slots[b.slot].mesh.slot()];
  const Pose a0 = pose_of(a, a.x0, a.q0), as = pose_of(a, a.x_sub, a.q_sub);
  const Pose a1 = pose_of(a, a.x, a.q);
  const Pose b0 = pose_of(b, b.x0, b.q0), bs = pose_of(b, b.x_sub, b.q_sub);
  const Pose b1 = pose_of(b, b.x, b.q);
  Sweep in_b, in_a;
  std::uint32_t geom = 0;
  // A sphere's own points are not swept (its speculative contact is exact for it): the other
  // body's points are swept through the sphere's mesh.
  if (!a.round) {
    sweep_chords(Surface{mb.blas, &mb}, ma.points, b0.inverse() * a0, bs.inverse() * as,
                 b1.inverse() * a1, in_b, geom, ma.points_reach);
  }
  if (!b.round) {
    sweep_chords(Surface{ma.blas, &ma}, mb.points, a0.inverse() * b0, as.inverse() * bs,
                 a1.inverse() * b1, in_a, geom, mb.points_reach);
  }
  const bool b_struck = in_b.t <= in_a.t;
  const Sweep& hit = b_struck ? in_b : in_a;
  if (hit.t > 1) return;
  // The hit in the struck body's frame at the hit time, then in the world.
  const float t = hit.t;
  const Pose struck = b_struck ? pose_of(b, b.x_sub + (b.x - b.x_sub) * t, nlerp(b.q_sub, b.q, t))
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

void Step::sweep() {
  if (w.static_scene && !w.static_geom_to_slot.empty()) {
    // Each body against the stationary scene alone: independent, so in tasks on the jobs.
    in_tasks(bodies.size(), 64, [this](std::size_t begin, std::size_t end) {
      for (std::size_t i = begin; i < end; ++i) {
        SolverBody& b = bodies[i];
        if (b.near_static && fast(b) && !is_sphere(b)) sweep_static(b);
      }
    });
  }
  for (const Manifold& m : manifolds) {
    if (m.b == kNone || m.count == 0) continue;
    SolverBody& a = bodies[m.a];
    SolverBody& b = bodies[m.b];
    if ((!fast(a) && !fast(b)) || (a.round && b.round)) continue;
    // Bodies that move together (a falling or settling pile) cannot pass through each other.
    const float relative = glm::length((a.x - a.x0) - (b.x - b.x0)) + turn_reach(a) + turn_reach(b);
    if (relative <= kLinearSlop) continue;
    sweep_pair(a, b);
  }
}

}  // namespace vw::dyn
