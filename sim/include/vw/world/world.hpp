#pragma once
// The world: stationary and movable models with rigid-body poses on Embree, queries, and the
// rigid-body simulation. No sockets, no clocks, no threads of its own: the caller hands it the
// time step, and Embree's builder threads are capped by WorldDef::threads.
//
// Order within a tick: inputs (kinematic targets, grabs, pushes) -> step(dt) -> queries.
// step() has one Embree commit phase; geometry changes, commits and queries never overlap.

#include <cstdint>
#include <memory>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "vw/geometry/mesh.hpp"
#include "vw/geometry/pose.hpp"
#include "vw/geometry/types.hpp"
#include "vw/ids.hpp"
#include "vw/world/jobs.hpp"

namespace vw {

enum class ModelKind : std::uint8_t {
  Stationary,  // coordinates fixed forever: floors, walls, buildings (one static Embree scene)
  Dynamic,     // simulated: needs a coherent mesh (mass properties come from it)
  Kinematic,   // moved by someone (heads, hands, doors): infinite mass, pushes dynamic bodies
};
const char* to_string(ModelKind k);

struct Material {
  float restitution = 0.3f;           // 0 = no bounce, 1 = elastic
  float friction = 0.6f;              // Coulomb coefficient
  float density = 500.0f;             // kg/m^3, used when mass is 0
  float mass = 0.0f;                  // kg; > 0 overrides density
  std::uint32_t color = 0xb4b4b4ffu;  // RGBA, for clients
  // A sphere's resistance to rolling (as Box2D's): the contact's torque against its spin is at
  // most this times the sphere's radius times the normal force. 0: a ball rolls on for ever.
  float rolling_resistance = 0.0f;
};

// How a dynamic mesh touches others. Auto: a sphere when the mesh is one (all vertices at one
// distance from the centre of mass), Convex when the mesh is convex, else Mesh.
enum class ShapeKind : std::uint8_t { Auto, Sphere, Convex, Mesh };

struct ModelDef {
  std::string name;
  MeshId mesh;
  ModelKind kind = ModelKind::Dynamic;
  Pose pose;
  Material material;
  Vec3 linear_velocity{0.0f};
  Vec3 angular_velocity{0.0f};  // rad/s, world frame
};

// Optional: a clock for StepProfile, in milliseconds. The world owns no clock of its own; without
// one the profile stays zero.
using ProfileClock = double (*)();

struct WorldDef {
  Vec3 gravity{0.0f, -9.81f, 0.0f};
  int substeps = 6;          // solver substeps per step (soft step)
  int solve_iterations = 1;  // per substep, with position bias
  int relax_iterations = 1;  // per substep, without bias (removes the bias energy)
  // Stiffness of the soft contact, capped at a quarter of the substep rate. A resting stack
  // sinks by about g / (2 pi hertz)^2 per body it carries: 0.03 mm at 90 Hz.
  float contact_hertz = 90.0f;
  float contact_damping = 10.0f;
  float max_push_speed = 3.0f;         // m/s: fastest that penetration is pushed out
  float restitution_threshold = 1.0f;  // m/s: slower impacts do not bounce
  float sleep_time = 0.5f;             // seconds below the thresholds before a body may sleep
  float sleep_linear = 0.05f;          // m/s
  float sleep_angular = 0.08f;         // rad/s
  float contact_margin = 0.02f;        // m: speculative contacts start this far apart
  float max_linear_speed = 100.0f;     // m/s clamp, a guard against explosions
  int threads = 1;                     // Embree's builder threads
  ProfileClock clock = nullptr;
};

// Step outputs: arrays filled by step(), cleared at its start (pull them after the step).
struct ContactEvent {
  ModelId a, b;  // a < b
};
// Milliseconds per phase of the last step (the caller owns the clock: WorldDef::clock). The
// substep phases are summed over the substeps; the phases add up to total.
struct StepProfile {
  double kinematic = 0;    // kinematic targets turned into velocities
  double commit = 0;       // Embree: models added since the last step, then the new poses
  double broadphase = 0;   // sweep and prune over the swept AABBs
  double narrowphase = 0;  // waking touched sleepers (pairs again), manifolds from the shapes
  double solve = 0;        // contact rows, warm start, solve and relax, sleeper pushes, restitution
  double integrate = 0;    // gravity, gyroscopic term, held bodies, positions and rotations
  double continuous = 0;   // swept hull points, time of impact and its impulse
  double sleep = 0;        // write-back, contact events, waking pushed sleepers, sleep
  double total = 0;
};

struct QueryFilter {
  std::span<const ModelId> ignore;  // e.g. the asker's own avatar
  // Only stationary models block or are hit (interest management's occlusion); `ignore` is not
  // consulted then.
  bool stationary_only = false;
};
struct RayHit {
  ModelId model;
  std::uint32_t triangle = 0;  // in the model's mesh
  Vec3 point{0.0f};            // world frame
  Vec3 normal{0.0f};           // world frame, unit, the triangle's front side (CCW)
  float distance = 0;
};
struct ClosestPoint {
  ModelId model;
  std::uint32_t triangle = 0;
  Vec3 point{0.0f};
  float distance = 0;
};

struct ModelInfo {
  ModelId id;
  std::string_view name;
  ModelKind kind;
  MeshId mesh;
  Material material;
  Pose pose;
  Vec3 linear_velocity, angular_velocity;
  float mass;  // 0 for stationary and kinematic
  bool sleeping;
};

// Whole dynamic state, enough to continue bit-identically after restore().
struct WorldSnapshot {
  std::uint64_t tick = 0;
  std::vector<std::uint8_t> bytes;
};

class World {
 public:
  explicit World(const WorldDef& def = {});
  ~World();
  World(const World&) = delete;
  World& operator=(const World&) = delete;

  const WorldDef& def() const;

  // Registers a mesh once; every model using it shares one Embree geometry in its own frame.
  // Checks the mesh (out-of-range indices, non-finite vertices are errors).
  Result<MeshId> add_mesh(std::string name, Mesh mesh, ShapeKind shape = ShapeKind::Auto);
  const Mesh* mesh(MeshId id) const;
  std::string_view mesh_name(MeshId id) const;
  bool mesh_coherent(MeshId id) const;
  std::size_t mesh_count() const;

  // A non-coherent mesh is refused as Dynamic, with the property that fails in the error.
  Result<ModelId> add_model(const ModelDef& def);
  Result<void> remove_model(ModelId id);
  bool valid(ModelId id) const;
  std::optional<ModelInfo> info(ModelId id) const;
  std::optional<ModelId> find(std::string_view name) const;
  std::vector<ModelId> models() const;  // in slot order
  std::size_t model_count() const;

  // Inputs, applied by the next step().
  Result<void> set_kinematic_target(ModelId id, const Pose& target);  // reached at step end
  Result<void> set_pose(ModelId id, const Pose& pose);                // teleport; wakes
  Result<void> set_velocity(ModelId id, const Vec3& linear, const Vec3& angular);
  // The whole dynamic state of one movable model at once (persistence): pose, velocities and
  // sleep. The pose is stored bit for bit, so its rotation must already be unit (|q| within
  // 1e-4 of 1); everything must be finite. sleeping = true puts a dynamic body to sleep with
  // zero velocities (kinematic models never sleep: an error); false wakes it with the given
  // velocities. Clears a kinematic target.
  Result<void> set_body_state(ModelId id, const Pose& pose, const Vec3& linear, const Vec3& angular,
                              bool sleeping);
  Result<void> apply_impulse(ModelId id, const Vec3& impulse, const Vec3& world_point);
  // The hand (kinematic) holds the body at the body's current offset from the hand.
  Result<void> grab(ModelId hand, ModelId body);
  // Lets go; the body keeps the hand's velocity (at the grab point), capped to max_speed.
  Result<void> release(ModelId hand, float max_speed = 20.0f);
  std::optional<ModelId> held_by(ModelId hand) const;

  // One fixed step of dt seconds (the caller's rate: 1/60, 1/90, 1/120).
  void step(float dt);
  // The step's parallel phases run through `jobs` (not owned; it must outlive its use here).
  // Null, the default: all on the calling thread. The result is the same either way.
  void set_jobs(sim::JobRunner* jobs);
  std::uint64_t tick() const;
  const StepProfile& profile() const;
  std::span<const ModelId> moved() const;  // awake dynamic and moved kinematic bodies
  std::span<const ContactEvent> contacts_begun() const;
  std::span<const ContactEvent> contacts_ended() const;
  std::span<const ModelId> woke() const;
  std::span<const ModelId> slept() const;

  WorldSnapshot snapshot() const;
  Result<void> restore(const WorldSnapshot& s);
  std::uint64_t state_hash() const;  // over poses, velocities, sleep state, tick

  // Queries (after step, or after commit() when nothing has been stepped yet).
  void commit();  // brings Embree up to date with the poses; step() calls it itself
  std::optional<RayHit> raycast(const Vec3& origin, const Vec3& direction, float max_distance,
                                const QueryFilter& filter = {}) const;
  bool line_of_sight(const Vec3& from, const Vec3& to, const QueryFilter& filter = {}) const;
  // out[i] = 1 when nothing stands between eye and targets[i] (batched with Embree's stream API).
  void visibility(const Vec3& eye, std::span<const Vec3> targets, std::span<std::uint8_t> out,
                  const QueryFilter& filter = {}) const;
  std::optional<ClosestPoint> closest_point(const Vec3& p, float radius,
                                            const QueryFilter& filter = {}) const;
  Result<bool> inside(ModelId id, const Vec3& p) const;  // coherent models only
  Result<bool> overlap(ModelId a, ModelId b) const;      // broad phase, then exact triangles

  struct Impl;
  Impl& impl() { return *impl_; }

 private:
  std::unique_ptr<Impl> impl_;
};

}  // namespace vw
