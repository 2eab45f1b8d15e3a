#pragma once
// The server's authority over what clients ask for: pure checks against a World, no sockets, no
// clocks. A client sends its own head and hand poses (never anything else's) and commands (grab,
// release, push); each is checked here and either obeyed or refused with a reason, and a refused
// input leaves the last accepted poses in force (the caller sends them back as a Correction).

#include <array>
#include <cstdint>
#include <optional>
#include <span>
#include <string>

#include "vw/geometry/pose.hpp"
#include "vw/geometry/types.hpp"
#include "vw/ids.hpp"
#include "vw/schema/vw_generated.h"
#include "vw/world/scenes.hpp"
#include "vw/world/world.hpp"

namespace vw::server {

// Where heads and hands may be: an axis-aligned box (docs/OPERATIONS.md, "The walkable volume").
struct WalkableVolume {
  Vec3 min{0.0f}, max{0.0f};
  bool contains(const Vec3& p) const {
    return p.x >= min.x && p.x <= max.x && p.y >= min.y && p.y <= max.y && p.z >= min.z &&
           p.z <= max.z;
  }
};

struct AuthorityLimits {
  float max_head_speed = 10.0f;    // m/s
  float max_hand_speed = 20.0f;    // m/s
  float speed_slack = 0.05f;       // m allowed beyond speed * elapsed (quantisation, jitter)
  float max_elapsed = 0.5f;        // s: a pause of longer does not earn a longer jump
  float hand_reach = 1.2f;         // m: hand from head
  float grab_reach = 0.3f;         // m: hand to the target's bounding sphere
  float max_throw_speed = 10.0f;   // m/s
  float max_push_impulse = 20.0f;  // N s
  float unit_tolerance = 1e-3f;    // | |q| - 1 | accepted, as the protocol's check_pose
  float world_extent = 10000.0f;   // m: |coordinate| beyond this is refused outright
  // Heads and hands outside it are refused; nullopt: no bound but world_extent (ServerCore sets
  // it from its world with walkable_volume()).
  std::optional<WalkableVolume> walkable;
};

enum class Part : std::uint8_t { Head = 0, LeftHand = 1, RightHand = 2 };
const char* to_string(Part p);

// The three models of one client's avatar, and their poses.
struct AvatarIds {
  ModelId head, left, right;
  ModelId operator[](Part p) const { return std::array{head, left, right}[std::size_t(p)]; }
  std::array<ModelId, 3> all() const { return {head, left, right}; }
};
struct AvatarPoses {
  Pose head, left, right;
  Pose& operator[](Part p) { return p == Part::Head ? head : p == Part::LeftHand ? left : right; }
  const Pose& operator[](Part p) const {
    return p == Part::Head ? head : p == Part::LeftHand ? left : right;
  }
};

// The avatar's shapes (kinematic): a head sphere and two hand boxes.
inline constexpr float kHeadRadius = 0.12f;
inline constexpr float kHandHalf[3] = {0.04f, 0.025f, 0.08f};
// Hands at spawn, in the head's frame (the eye looks down -z).
inline constexpr float kSpawnHandOffset[3] = {0.25f, -0.45f, -0.3f};  // right; left mirrors x

// Where the hands start for a head pose.
AvatarPoses spawn_poses(const Pose& head);

// Headroom above the highest spawn head, for worlds with nothing stationary above the heads.
inline constexpr float kMinHeadroom = 1.1f;  // m
// The walkable volume of a world: the bounding box of its stationary models (floor, walls), its
// top lowered by kHeadRadius so no part of a head reaches over the tallest wall; grown to hold
// every spawn point's avatar (ServerCore's origin spawn when there are none); and, when nothing
// stationary rises above the highest spawn head (a bare floor), kMinHeadroom above that head.
// The walls themselves are kept by check_input's ray test; this box is the ceiling and the
// outer edge. nullopt when the world has no stationary model (nothing to bound it by).
std::optional<WalkableVolume> walkable_volume(const World& world, const scenes::SceneInfo& scene);

// Registers the avatar meshes once per World; add_avatar uses them.
struct AvatarMeshes {
  MeshId head, hand;
};
Result<AvatarMeshes> add_avatar_meshes(World& world);
// Adds the three kinematic models named "<name>/head", "<name>/left_hand", "<name>/right_hand".
Result<AvatarIds> add_avatar(World& world, const AvatarMeshes& meshes, const std::string& name,
                             const AvatarPoses& poses, std::uint32_t color);
void remove_avatar(World& world, const AvatarIds& ids);

struct InputVerdict {
  AvatarPoses accepted;  // what is now in force
  std::array<bool, 3> part_ok{true, true, true};
  std::string reason;  // empty when everything was accepted
  bool ok() const { return part_ok[0] && part_ok[1] && part_ok[2]; }
};

// Checks a proposed head and hands against the last accepted poses, `elapsed` seconds after
// them: finite, unit quaternion, inside limits.walkable, within the speed limits, not passing
// through stationary models (ignoring the avatar itself), hands within reach of the (accepted)
// head. Each part is judged on its own; a refused part keeps its last accepted pose. Needs the
// World committed.
InputVerdict check_input(const World& world, const AvatarIds& avatar, const AvatarPoses& last,
                         const AvatarPoses& proposed, float elapsed,
                         const AuthorityLimits& limits = {});

// One step of a kinematic avatar part towards its accepted pose: all the way when that is
// within max_step metres, else max_step along the way (the rotation by the same fraction,
// normalised lerp). Inputs that arrive unevenly (none for k ticks, then a jump k ticks long)
// would otherwise move the part k ticks' worth in one step: its velocity, with which it hits
// and throws bodies, would spike k times over the client's real speed.
Pose step_towards(const Pose& current, const Pose& goal, float max_step);

// The first stationary model on the segment from a to b (ignoring `ignore`), if any; a null
// model when one blocks it but more than 16 movable models on the way hide which.
std::optional<RayHit> stationary_between(const World& world, const Vec3& a, const Vec3& b,
                                         std::span<const ModelId> ignore);

struct CommandVerdict {
  bool ok = false;
  std::string reason;                                // why not, for people
  proto::CommandCode code = proto::CommandCode::Ok;  // why not, for programs (CommandResult)
};

// Grab: the target is dynamic, within grab_reach of the hand, in line of sight of the head (no
// stationary model between), and held by no one else (World::grab refuses a second holder).
// `accepted_hand`: where the server last accepted the client's hand (its newest Input), which
// the kinematic hand, driven at its speed limit, may not have reached yet: the target is in
// reach of either (a loaded server's hand lags its Inputs by several ticks; that lag is the
// server's, and refused grabs the client made at arm's length).
CommandVerdict command_grab(World& world, const AvatarIds& avatar, Part hand, ModelId target,
                            const AuthorityLimits& limits = {},
                            std::optional<Vec3> accepted_hand = std::nullopt);
// Release: lets go of what the hand holds, with the client's throw velocity capped at
// max_throw_speed. A zero velocity keeps the hand's own, also capped: `hand_velocity` when
// given (the server's HandVelocity estimate), else the simulation's last step of the hand
// (which a burst of inputs after a gap makes several ticks' motion in one step: a spike).
CommandVerdict command_release(World& world, const AvatarIds& avatar, Part hand,
                               const Vec3& throw_velocity, const AuthorityLimits& limits = {},
                               std::optional<Vec3> hand_velocity = std::nullopt);

// A hand's velocity for a throw, from the inputs' own clocks (Input.client_time_us) rather than
// from when they arrived or which tick judged them: the least-squares slope of position over
// time across the samples of the last `window_s` seconds of client time (smoothing the jitter
// of a 60-90 Hz tracker), capped at max_speed. A client can lie about its clock, but no more
// than it can about Release.release_velocity, which has the same cap.
class HandVelocity {
 public:
  explicit HandVelocity(float window_s = 0.1f) : window_us_(window_s * 1e6f) {}
  // A sample, arrived at server time `arrived_s`; one not newer than the newest (reordered,
  // duplicated) or not finite is ignored.
  void add(std::uint64_t client_time_us, const Vec3& p, double arrived_s);
  // At server time now_s. Zero with fewer than two samples, when they span less than 5 ms, or
  // when nothing arrived for the window (a client whose frames stalled while it stood still
  // would otherwise throw with the speed it had before the stall).
  Vec3 estimate(float max_speed, double now_s) const;
  std::size_t samples() const { return n_; }

 private:
  static constexpr std::size_t kMax = 32;  // 100 ms at 120 Hz, with room
  struct Sample {
    std::uint64_t t_us;
    Vec3 p;
  };
  float window_us_;
  std::array<Sample, kMax> ring_{};
  std::size_t head_ = 0, n_ = 0;  // ring_[(head_ + i) % kMax], i < n_, oldest first
  double arrived_s_ = 0;          // when the newest sample arrived
};
// Push: an impulse (capped at max_push_impulse) on a dynamic target within reach (of the hand
// or its accepted pose, as for a grab) and in sight.
CommandVerdict command_push(World& world, const AvatarIds& avatar, Part hand, ModelId target,
                            const Vec3& impulse, const AuthorityLimits& limits = {},
                            std::optional<Vec3> accepted_hand = std::nullopt);

}  // namespace vw::server
