#pragma once
// The world's internals, shared by world.cpp (storage, step, snapshot), world_embree.cpp
// (scenes, commit, queries) and dynamics.cpp (contacts and the solver). Not a public header.

#include <embree3/rtcore.h>

#include <array>
#include <atomic>
#include <cstdint>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include "vw/geometry/mesh_check.hpp"
#include "vw/world/world.hpp"

namespace vw {

inline constexpr std::uint32_t kNone = 0xffffffffu;

struct MeshData {
  std::string name;
  Mesh mesh;
  MeshReport report;
  bool coherent = false;
  std::string incoherent_reason;  // which property fails, for the error when used as dynamic

  // Mass properties for density 1, in the mesh frame (valid when coherent).
  double volume = 0;
  Vec3 com{0.0f};
  Mat3 inertia_unit{0.0f};  // about the centre of mass

  ShapeKind shape = ShapeKind::Mesh;
  float radius = 0;          // Sphere: its radius; otherwise the bound about `com`
  std::vector<Vec4> planes;  // Convex: outward faces n.x + w <= 0 inside (mesh frame)
  std::vector<Vec3> points;  // contact points (hull or mesh vertices, mesh frame)
  float points_reach = 0;    // the farthest contact point from the mesh origin
  float min_width = 0;       // Sphere: the diameter; Convex: the thinnest across parallel faces
  Vec3 aabb_min{0.0f}, aabb_max{0.0f};  // mesh frame
  // Convex: the hull's edges (vertex indices), each with the index of its direction in
  // edge_dirs (unit, mesh frame, one per set of parallel edges): the edge-edge axes of SAT.
  std::vector<std::array<std::uint32_t, 3>> edges;
  std::vector<Vec3> edge_dirs;

  RTCScene blas = nullptr;  // the mesh alone, in its own frame, committed once
};

// Hot per-body state, touched every step.
struct BodyState {
  Pose pose;     // the model's frame (the mesh frame)
  Vec3 v{0.0f};  // velocity of the centre of mass
  Vec3 w{0.0f};  // angular velocity, world frame
};

struct Slot {
  std::uint32_t generation = 0;
  bool alive = false;
  ModelKind kind = ModelKind::Stationary;
  MeshId mesh;
  std::string name;
  Material material;

  float inv_mass = 0;
  Mat3 inv_inertia_local{0.0f};  // about the centre of mass, mesh frame
  Vec3 com_local{0.0f};

  bool sleeping = false;
  float sleep_timer = 0;
  // Asleep: the sideways push from awake bodies beyond what its friction holds, summed over
  // the steps it has gone on (islands.cpp wake_pushed); 0 once a step passes without one.
  float push_excess = 0;

  // Kinematic: the target for the next step, if any.
  bool has_target = false;
  bool target_driven = false;  // moved to a target last step: stops unless a new one comes
  Pose target;

  // Grab: the body this hand holds (slot), and the body's pose relative to the hand.
  std::uint32_t holding = kNone;
  std::uint32_t held_by = kNone;
  Pose hold_offset;

  // Stationary: the mesh's vertices in world coordinates (fixed forever), for contacts.
  std::vector<Vec3> world_vertices;

  // Embree: the instance's geometry id in the top-level scene (movable) or the geometry id in
  // the static scene (stationary).
  std::uint32_t rtc_geom = kNone;
  bool moved_since_commit = true;
};

struct ContactCache;     // contact_cache.hpp
struct DynamicsScratch;  // dynamics.cpp
struct DynamicsScratchDeleter {
  void operator()(DynamicsScratch* s) const;
};

struct World::Impl {
  WorldDef def;
  std::uint64_t tick = 0;

  std::vector<MeshData> meshes;
  std::vector<Slot> slots;
  std::vector<BodyState> states;  // parallel to slots
  std::vector<std::uint32_t> free_slots;

  // Step outputs.
  StepProfile profile;
  std::vector<ModelId> moved, woke, slept;
  std::vector<ContactEvent> begun, ended;

  // Embree (world_embree.cpp).
  RTCDevice device = nullptr;
  RTCScene static_scene = nullptr;  // stationary models, world coordinates, built once
  RTCScene top = nullptr;           // one instance of static_scene + one per movable model
  std::uint32_t static_instance = kNone;
  std::atomic<bool> static_dirty{true};
  std::atomic<bool> top_dirty{true};
  mutable std::mutex commit_mutex;  // ensure_committed: one query commits, the others wait
  std::vector<std::uint32_t> top_geom_to_slot;     // instance geometry id -> slot
  std::vector<std::uint32_t> static_geom_to_slot;  // static geometry id -> slot
  std::string embree_error;  // last message of Embree's error callback (device errors)

  // Dynamics (dynamics.cpp) keeps its warm-start impulses and touching pairs between steps.
  std::unique_ptr<ContactCache> contacts;
  std::vector<std::uint32_t> sweep_order;  // broad phase: movable slots sorted on min x
  std::unique_ptr<DynamicsScratch, DynamicsScratchDeleter> scratch;
  sim::JobRunner* jobs = nullptr;  // World::set_jobs; null: the step runs on the caller alone

  explicit Impl(const WorldDef& d);
  ~Impl();

  void wake(std::uint32_t slot);  // clears the sleep timer; records a woke event if asleep
  Mat3 inv_inertia_world(std::uint32_t slot) const;

  ModelId id_of(std::uint32_t slot) const { return {slot + 1, slots[slot].generation}; }
  // The slot of a live model, or kNone.
  std::uint32_t slot_of(ModelId id) const;

  // --- world_embree.cpp ---
  void embree_init();
  void embree_release();
  Result<void> embree_build_mesh(MeshData& m);  // m.blas
  void embree_add_model(std::uint32_t slot);    // static geometry or top-level instance
  void embree_remove_model(std::uint32_t slot);
  void embree_commit();           // instance transforms from poses; commits
  void ensure_committed() const;  // before a query: commits structural changes, if any

  // --- dynamics.cpp ---
  void dynamics_init();
  void dynamics_step(float dt);
  void dynamics_forget(std::uint32_t slot);  // a removed model leaves the contact cache
};

}  // namespace vw
