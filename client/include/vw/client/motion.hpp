#pragma once
// Where a client's own head and hands come from: a pose source sampled at the client's input
// rate, with t in seconds since the session started streaming. Pure.
//
//   auto walk = std::make_shared<vw::client::ScriptedMotion>(spawn, /*seed=*/7);
//   auto trace = vw::client::TraceMotion::load("walk.jsonl");   // Result<shared_ptr<...>>
//   session.set_pose_source(walk);
//
// Trace files are JSON lines, one sample per line, times increasing:
//   {"t": 0.0, "head": [qw,qx,qy,qz,px,py,pz], "left": [...], "right": [...]}
// "left"/"right" may be omitted (then the hands follow the head as at spawn). Between samples
// the poses are interpolated (slerp + lerp); after the last one the trace loops.

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "vw/geometry/pose.hpp"
#include "vw/geometry/types.hpp"

namespace vw::client {

struct AvatarPose {
  Pose head{}, left{}, right{};
};

// The hands where the server puts them at spawn, for a head pose: in the head's frame, the
// right hand at (0.25, -0.45, -0.3), the left mirrored (server/authority.hpp spawn_poses).
AvatarPose spawn_avatar(const Pose& head);

class PoseSource {
 public:
  virtual ~PoseSource() = default;
  virtual AvatarPose sample(double t_seconds) = 0;
};

// Fixed poses (set_head / set_hands).
class FixedMotion final : public PoseSource {
 public:
  explicit FixedMotion(const AvatarPose& p) : pose_(p) {}
  AvatarPose sample(double) override { return pose_; }

 private:
  AvatarPose pose_;
};

// A walk on a circle of `radius` around a point beside the spawn (starting exactly at the
// spawn), the head yawing and pitching gently, the hands reaching forward and back. Speeds stay
// well under the server's limits (head 10 m/s, hands 20 m/s, reach 1.2 m).
class ScriptedMotion final : public PoseSource {
 public:
  ScriptedMotion(const Pose& spawn, std::uint64_t seed, float radius = 0.4f);
  AvatarPose sample(double t_seconds) override;
  // Hands moved towards a point (bots reaching for a body): blend in [0, 1] for the right hand.
  void set_reach(const Vec3& world_target, float blend) {
    reach_target_ = world_target;
    reach_blend_ = blend;
  }

 private:
  Pose spawn_;
  float radius_, speed_, phase_, yaw_amp_, pitch_amp_;
  Vec3 reach_target_{0};
  float reach_blend_ = 0;
};

class TraceMotion final : public PoseSource {
 public:
  struct Sample {
    double t = 0;
    AvatarPose pose;
  };
  // Errors name the file and the line.
  static Result<std::shared_ptr<TraceMotion>> load(const std::string& path);
  static Result<std::shared_ptr<TraceMotion>> parse(const std::string& text,
                                                    const std::string& what = "trace");
  AvatarPose sample(double t_seconds) override;
  const std::vector<Sample>& samples() const { return samples_; }

 private:
  std::vector<Sample> samples_;
};

}  // namespace vw::client
