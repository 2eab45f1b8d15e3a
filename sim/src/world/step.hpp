#pragma once
// The rigid-body step's shared state, not a public header. World::Impl::dynamics_step
// (dynamics.cpp) runs the phases in order, one file each:
//   broad_phase.cpp     sweep and prune over the swept AABBs
//   narrow_phase.cpp    contact manifolds from the shapes, waking touched islands (the
//                       stationary contacts in tasks on World::set_jobs' runner)
//   contact_solver.cpp  soft-step sequential impulses: warm start, solve, relax, restitution
//   integrate.cpp       kinematic targets, gravity and gyroscopic term, positions, write-back
//   continuous.cpp      swept hull points and time of impact, each substep (against the
//                       stationary scene in tasks on World::set_jobs' runner)
//   islands.cpp         islands and sleep, sleeping bodies woken by pushes
// Ordered by slot; the parallel phases (World::set_jobs) merge their tasks' outputs in task
// order: the same inputs give the same bits, on any number of threads.
#include <embree3/rtcore.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <functional>
#include <utility>
#include <vector>

#include <glm/geometric.hpp>
#include <glm/matrix.hpp>

#include "contact_cache.hpp"
#include "vw/geometry/closest.hpp"
#include "world_impl.hpp"

namespace vw {
namespace dyn {
inline constexpr float kLinearSlop = 0.005f;  // m: touching, and the tolerance of face tests
inline constexpr float kMaxAngularSpeed = 100.0f;
inline constexpr std::uint32_t kSideB = 0x80000000u;
// A sphere's contact normal more than about 2.5 degrees off a stationary triangle's face
// normal (cos > this): at the triangle's edge or corner, re-taken each substep.
inline constexpr float kEdgeTilt = 0.999f;

inline std::uint64_t pair_key(std::uint32_t a, std::uint32_t b) {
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

// The first triangle of `scene` on the ray from o along the unit direction d within len.
inline RTCRayHit first_hit(RTCScene scene, const Vec3& o, const Vec3& d, float len) {
  RTCIntersectContext ctx;
  rtcInitIntersectContext(&ctx);
  RTCRayHit rh;
  rh.ray.org_x = o.x, rh.ray.org_y = o.y, rh.ray.org_z = o.z;
  rh.ray.dir_x = d.x, rh.ray.dir_y = d.y, rh.ray.dir_z = d.z;
  rh.ray.tnear = 0;
  rh.ray.tfar = len;
  rh.ray.time = 0;
  rh.ray.mask = 0xffffffffu;
  rh.ray.id = 0;
  rh.ray.flags = 0;
  rh.hit.geomID = RTC_INVALID_GEOMETRY_ID;
  rh.hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
  rtcIntersect1(scene, &ctx, &rh);
  return rh;
}

// --- solver data ------------------------------------------------------------------------------

// What the solver's inner loop reads (velocities, mass, the position and turn of the contact
// points) comes first, in one cache line.
struct alignas(64) SolverBody {
  Vec3 v;
  float inv_mass;
  Vec3 w;
  bool round = false;          // a sphere: its contact points do not turn with it
  Vec3 x;                      // centre of mass now
  Quat dq = Quat::identity();  // q * q0^-1: the rotation so far this step
  Mat3 turn{1.0f};             // dq as a matrix, for the contact points' lever arms
  Vec3 x0;                     // centre of mass at the step's start
  std::uint32_t slot;
  Quat q, q0;
  Vec3 x_sub{0.0f};  // centre of mass and rotation at the substep's start (sweeps)
  Quat q_sub = Quat::identity();
  Mat3 inv_inertia;
  Mat3 inertia_local{0.0f};  // about the centre of mass, mesh frame (for the gyroscopic term)
  bool dynamic;
  bool touched = false;      // had a contact point this step
  bool turning = false;      // turns fast: contact rows re-evaluated each substep
  Vec3 turn_offset{0.0f};    // midpoint minus end angular velocity of the gyroscopic update
  float radius = 0;          // the mesh's bound about the centre of mass
  float turned = 0;          // turn_reach: how far the rotation since the step's start moved it
  bool near_static = false;  // has a contact (maybe speculative) on stationary geometry
  bool frozen = false;       // asleep, touched by an awake body: immovable this step

  // A contact point's lever arm now, from the one at the step's start.
  Vec3 lever(const Vec3& anchor) const { return round ? anchor : turn * anchor; }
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
  // A sphere at a stationary edge or corner: the normal is the line from the centre to the
  // closest point of the two triangles (the one touched at the step's start and the one met at
  // an edge), re-taken every substep as the sphere turns about the edge (edge_geom is kNone
  // otherwise).
  std::uint32_t edge_geom = kNone, edge_prim[2] = {0, 0};
  Vec3 edge_point{0.0f};
  float edge_radius = 0;
  // Rolling resistance: the most angular impulse per unit normal impulse (coefficient times
  // the sphere's radius; 0: none), the accumulated angular impulse on B and its mass.
  float rolling = 0;
  Vec3 rolling_impulse{0.0f};
  Mat3 rolling_mass{0.0f};
  float pushed = 0;  // normal impulse summed over the substeps (a frozen side: does it wake?)
  std::uint32_t cached = kNone;  // its entry in the step's `built` manifold cache, if any
};

// Points found by the shape tests before they become solver contacts.
struct RawPoint {
  Vec3 pa, pb;  // on A's and on B's surface, world
  float s;      // separation along n
  std::uint32_t feature;
  Vec3 n;  // for per-point shapes the normal may differ point by point
};

inline void tangents(const Vec3& n, Vec3& t1, Vec3& t2) {
  t1 = std::fabs(n.x) < 0.57735f ? glm::normalize(glm::cross(n, Vec3(1, 0, 0)))
                                 : glm::normalize(glm::cross(n, Vec3(0, 1, 0)));
  t2 = glm::cross(n, t1);
}

struct SweepBox {
  Vec3 lo, hi;
};

// A box in the sweep's order, with its slot: the sweep reads these in sequence.
struct SortedBox {
  float lo_x, hi_x, lo_y, hi_y, lo_z, hi_z;
  std::uint32_t slot;
  bool dynamic;
};

}  // namespace dyn

// One task's share of the narrow phase (a run of bodies' stationary contacts): its manifolds
// and points, merged into the step's in task order, and the shape tests' working arrays.
struct ContactLane {
  std::vector<dyn::Manifold> manifolds;
  std::vector<dyn::ContactPoint> points;
  std::vector<CachedManifold> built;
  std::vector<CachedStatic> built_statics;
  std::vector<dyn::RawPoint> raw, near;
  std::vector<dyn::ClosestQuery::Candidate> gathered;
  std::vector<dyn::ClosestQuery> hits;                         // a sphere's, per geometry
  std::vector<std::pair<std::uint32_t, dyn::RawPoint>> found;  // and a hull's, per point
};

// The step's working arrays, kept by the world between steps so that a step allocates nothing
// once the world has settled in.
struct DynamicsScratch {  // world_impl.hpp holds it
  std::vector<dyn::SweepBox> boxes;
  std::vector<dyn::SolverBody> bodies;
  std::vector<std::uint32_t> body_of;  // slot -> solver body, or kNone
  std::vector<dyn::SortedBox> sorted;
  std::vector<std::pair<std::uint32_t, std::uint32_t>> overlaps;  // slots, a < b: every one
  std::vector<std::pair<std::uint32_t, std::uint32_t>> pairs;     // those with a mover
  std::vector<dyn::Manifold> manifolds;
  std::vector<dyn::ContactPoint> points;
  std::vector<CachedManifold> built;        // this step's convex manifolds, for the contact cache
  std::vector<CachedStatic> built_statics;  // and convex bodies' stationary contacts
  std::vector<dyn::RawPoint> raw, near;
  std::vector<dyn::ClosestQuery::Candidate> gathered;
  std::vector<std::uint32_t> frozen_manifolds;  // manifolds with a frozen side
  std::vector<dyn::ClosestQuery> hits;          // static_contacts: a sphere's, per geometry
  std::vector<std::pair<std::uint32_t, dyn::RawPoint>> found;  // and a hull's, per point
  std::vector<std::uint32_t> movers;  // awake dynamic slots, for the stationary contacts
  std::vector<std::pair<std::uint32_t, std::uint32_t>> awake_pairs;  // neither side asleep
  std::vector<ContactLane> lanes;                                    // their tasks' outputs
  std::vector<std::pair<std::uint32_t, Vec3>> pushed_across;         // wake_pushed: per sleeper
  std::vector<std::pair<std::uint32_t, std::uint32_t>> wake_edges;   // wake_touched: touching
  // sleep(): per solver body, and the islands of ready bodies.
  std::vector<std::uint8_t> keep_awake, ready, supported, blocked;
  std::vector<std::uint32_t> parent;
  std::vector<std::uint64_t> touching, diff;  // store_and_events: this step's touching pairs
};

namespace dyn {

struct Step {
  Step(World::Impl& world, float step_dt)
      : w(world),
        dt(step_dt),
        bodies(world.scratch->bodies),
        body_of(world.scratch->body_of),
        pairs(world.scratch->pairs),
        manifolds(world.scratch->manifolds),
        points(world.scratch->points),
        built(world.scratch->built),
        built_statics(world.scratch->built_statics),
        raw(world.scratch->raw),
        near_points(world.scratch->near),
        gathered(world.scratch->gathered),
        frozen_manifolds(world.scratch->frozen_manifolds),
        hits(world.scratch->hits),
        found(world.scratch->found) {
    bodies.clear();
    manifolds.clear();
    points.clear();
    built.clear();
    built_statics.clear();
    raw.clear();
    frozen_manifolds.clear();
  }
  // A task of the narrow phase: the step's bodies, its own outputs and working arrays.
  Step(const Step& main, ContactLane& lane)
      : w(main.w),
        dt(main.dt),
        bodies(main.bodies),
        body_of(main.body_of),
        pairs(main.pairs),
        manifolds(lane.manifolds),
        points(lane.points),
        built(lane.built),
        built_statics(lane.built_statics),
        raw(lane.raw),
        near_points(lane.near),
        gathered(lane.gathered),
        frozen_manifolds(main.frozen_manifolds),
        hits(lane.hits),
        found(lane.found) {
    manifolds.clear();
    points.clear();
    built.clear();
    built_statics.clear();
    raw.clear();
  }
  World::Impl& w;
  float dt;
  std::vector<SolverBody>& bodies;
  std::vector<std::uint32_t>& body_of;
  std::vector<std::pair<std::uint32_t, std::uint32_t>>& pairs;
  std::vector<Manifold>& manifolds;
  std::vector<ContactPoint>& points;
  std::vector<CachedManifold>& built;
  std::vector<CachedStatic>& built_statics;
  std::vector<RawPoint>& raw;
  std::vector<RawPoint>& near_points;
  std::vector<ClosestQuery::Candidate>& gathered;
  std::vector<std::uint32_t>& frozen_manifolds;
  std::vector<ClosestQuery>& hits;
  std::vector<std::pair<std::uint32_t, RawPoint>>& found;
  bool normal_in_b = false;  // convex_convex: its normal is a face normal of B (else of A)

  // A convex pair's manifold is reused (convex_pair) while each point has drifted less than
  // this across the normal and B has turned less than about a degree relative to A (the cosine
  // of half the angle) since its points were found: Jolt's body pair cache tolerances.
  static constexpr float kReuseDrift = 0.001f;
  static constexpr float kReuseTurn = 0.99996f;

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

  // A sleeping body that an awake dynamic body runs into faster than this wakes; slower, it
  // stays asleep and immovable (so a pile's last movers do not keep the rest awake).
  float wake_speed() const { return kWakeSpeedFactor * w.def.sleep_linear; }
  static constexpr float kWakeSpeedFactor = 2.0f;
  // A sleeping body that takes more than this many times its own weight over a step from
  // awake bodies resting on it wakes (a load it was not asleep under). Not 3: in a pile of
  // eight layers a sleeper under a column of settling bodies carries that much, and woke over
  // and over (the 2,000-body pile stayed about 65 % asleep).
  static constexpr float kWakeLoad = 10.0f;
  static constexpr float kPushApproach = 0.5f;
  bool runs_into(std::uint32_t slot) const { return reach(slot) > wake_speed() * dt; }

  // How far a body's surface can travel this step: for speculative contacts and the AABBs.
  float reach(std::uint32_t slot) const {
    const BodyState& st = w.states[slot];
    const MeshData& m = w.meshes[w.slots[slot].mesh.slot()];
    return (glm::length(st.v) + glm::length(st.w) * m.radius) * dt;
  }

  // A body that turns fast turns its contact points with it: lever arms and the world inverse
  // inertia taken at the step's start would then apply impulses at the wrong places and add
  // energy (a thin plank spinning against a wall). Those are re-evaluated each substep.
  static constexpr float kTurnPerSubstep = 0.02f;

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
  static constexpr float kSameTime = 0.05f;
  static constexpr float kChordLead = 0.05f;  // m, see sweep_chords

  // --- broad_phase.cpp ---
  void broad_phase();
  void active_pairs();

  // --- narrow_phase.cpp ---
  void point_against(const ClosestQuery& q, const Vec3& p, float limit, std::uint32_t feature,
                     const Pose* b_pose);
  void sphere_against_mesh(const MeshData& ma, const Pose& pa, const MeshData& mb, const Pose* pb,
                           float limit, bool swap);
  void sphere_sphere(const MeshData& ma, const Pose& pa, const MeshData& mb, const Pose& pb,
                     float limit);
  void points_against_mesh(const MeshData& ma, const Pose& pa, const MeshData& mb, const Pose* pb,
                           float limit, std::uint32_t side, bool swap);
  void convex_convex(const MeshData& ma, const Pose& pa, const MeshData& mb, const Pose& pb,
                     float limit);
  void reduce();
  void emit(std::uint32_t slot_a, std::uint32_t slot_b, bool b_static);
  void convex_pair(std::uint32_t a, std::uint32_t b, const MeshData& ma, const Pose& pa,
                   const MeshData& mb, const Pose& pb, float limit);
  void pair_contacts(std::uint32_t a, std::uint32_t b);
  void static_contacts(std::uint32_t a);
  bool reuse_statics(std::uint32_t a, const Pose& pa, float limit);
  static bool face_toward(RTCScene scene, const Vec3& p, const Vec3& centre, RawPoint& r,
                          std::uint32_t& geom);
  Vec3 static_closest(std::uint32_t geom, std::uint32_t prim, const Vec3& p) const;
  std::uint32_t edge_ahead(const ClosestQuery& hit, const Vec3& ahead, float radius) const;
  void add_body(std::uint32_t slot);
  void add_frozen(std::uint32_t slot);
  bool wake_touched();
  void static_contacts_all();
  void merge_lanes(std::size_t tasks);
  bool in_parallel(std::size_t count, std::size_t chunk) const;
  void in_tasks(std::size_t count, std::size_t chunk,
                const std::function<void(std::size_t, std::size_t)>& task) const;
  void narrow_phase();

  // --- contact_solver.cpp ---
  void prepare();
  static void jacobians(const Manifold& m, ContactPoint& c, const Vec3& ra, const Vec3& rb,
                        float ma, float mb, const Mat3& ia, const Mat3& ib);
  void refresh_turning(float h);
  void refresh_sphere_normals(float h);
  void refresh_edge_normal(Manifold& m);
  void turn_normal(Manifold& m, const Vec3& n, const Vec3& ra, const Vec3& rb);
  void mark_touched();
  float relative(const Manifold& m, const ContactPoint& c, int d) const;
  void apply(const Manifold& m, const ContactPoint& c, float ln, float l1, float l2);
  void warm_start();
  void roll_resistance(Manifold& m, float normal);
  float separation(const Manifold& m, const ContactPoint& c) const;
  void solve(float h, bool use_bias);
  void restitution();
  void tally_pushes();
  void store_and_events();

  // --- continuous.cpp ---
  Pose pose_of(const SolverBody& b, const Vec3& x, const Quat& q) const;
  static float turn_reach(const SolverBody& b) { return b.turned; }
  static void update_turn(SolverBody& b);
  float travel(const SolverBody& b) const;
  bool fast(const SolverBody& b) const;
  bool is_sphere(const SolverBody& b) const;
  struct Surface {  // what hull points are swept through, in its own frame
    RTCScene scene;
    const MeshData* mesh;          // null: the stationary scene (Embree rays)
    const Vec3* centre = nullptr;  // stationary: the body's centre at the substep's end
    bool enter(const Vec3& a, const Vec3& d, float len, float& s, Vec3& n,
               std::uint32_t& geom) const;
    bool inside(const Vec3& p) const;  // Sphere or Convex mesh only
  };
  static float chord_bound(const Pose& from, const Pose& to, float reach);
  static void sweep_chords(const Surface& surface, const std::vector<Vec3>& pts, const Pose& p0,
                           const Pose& ps, const Pose& p1, Sweep& best, std::uint32_t& geom,
                           float reach = -1);
  void rewind(SolverBody& b, float t) const;
  static void impact(SolverBody& a, SolverBody* b, const Vec3& p, const Vec3& n, float e,
                     float threshold);
  void sweep_static(SolverBody& b);
  void sweep_pair(SolverBody& a, SolverBody& b);
  void sweep();

  // --- integrate.cpp ---
  void kinematic_velocities();
  void drive_held(float h);
  static void integrate_rotation(Quat& q, const Vec3& om, float h);
  static void gyroscopic(SolverBody& b, float h);
  static Mat3 skew(const Vec3& a);
  void integrate_velocities(float h);
  void integrate_positions(float h);
  void write_back();

  // --- islands.cpp ---
  void wake_pushed();
  void sleep();
};

}  // namespace dyn
}  // namespace vw
