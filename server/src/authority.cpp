#include "vw/server/authority.hpp"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <limits>
#include <span>
#include <utility>
#include <vector>

#include "vw/geometry/primitives.hpp"
#include "vw/geometry/quaternion.hpp"

namespace vw::server {
namespace {

bool finite(const Vec3& v) {
  return std::isfinite(v.x) && std::isfinite(v.y) && std::isfinite(v.z);
}
bool finite(const Quat& q) {
  return std::isfinite(q.a) && std::isfinite(q.b) && std::isfinite(q.c) && std::isfinite(q.d);
}

using C = proto::CommandCode;

CommandVerdict refuse(proto::CommandCode code, std::string reason) {
  return {false, std::move(reason), code};
}

ModelId hand_id(const AvatarIds& a, Part hand) {
  return hand == Part::LeftHand ? a.left : a.right;
}

// Largest distance of the target's mesh from its origin: its bounding sphere about the pose.
float bounding_radius(const World& world, const ModelInfo& info) {
  const Mesh* mesh = world.mesh(info.mesh);
  return mesh ? origin_radius(*mesh) : 0.0f;
}

// Common to grab and push: the hand exists, the target is dynamic, near the hand and visible
// from the head.
CommandVerdict check_reach(const World& world, const AvatarIds& avatar, Part hand, ModelId target,
                           const AuthorityLimits& limits, const char* what,
                           std::optional<Vec3> accepted_hand) {
  if (hand == Part::Head)
    return refuse(C::NoHand, std::string(what) + ": a head has no hand to use");
  const auto h = world.info(hand_id(avatar, hand));
  const auto head = world.info(avatar.head);
  if (!h || !head) return refuse(C::AvatarGone, std::string(what) + ": the avatar is gone");
  const auto t = world.info(target);
  if (!t) return refuse(C::UnknownModel, std::string(what) + ": no such model");
  if (t->kind != ModelKind::Dynamic) {
    return refuse(C::NotDynamic, std::string(what) + ": model '" + std::string(t->name) + "' is " +
                                     to_string(t->kind) + ", not dynamic");
  }
  float centre = glm::length(t->pose.p - h->pose.p);
  if (accepted_hand && finite(*accepted_hand)) {
    centre = std::min(centre, glm::length(t->pose.p - *accepted_hand));
  }
  const float dist = centre - bounding_radius(world, *t);
  if (dist > limits.grab_reach) {
    return refuse(C::OutOfReach,
                  std::string(what) + ": model '" + std::string(t->name) + "' is out of reach");
  }
  // Only stationary models hide a body: another avatar (two pages joining at one spawn point
  // stand inside each other's heads) or another body in the way does not.
  std::array<std::uint8_t, 1> seen{0};
  world.visibility(head->pose.p, std::span<const Vec3>(&t->pose.p, 1), seen, QueryFilter{{}, true});
  if (seen[0] == 0) {
    return refuse(C::NotInSight,
                  std::string(what) + ": model '" + std::string(t->name) + "' is not in sight");
  }
  return {true, {}};
}

}  // namespace

const char* to_string(Part p) {
  switch (p) {
    case Part::Head:
      return "head";
    case Part::LeftHand:
      return "left hand";
    case Part::RightHand:
      return "right hand";
  }
  return "?";
}

AvatarPoses spawn_poses(const Pose& head) {
  const Vec3 right{kSpawnHandOffset[0], kSpawnHandOffset[1], kSpawnHandOffset[2]};
  const Vec3 left{-right.x, right.y, right.z};
  return {head, Pose{head.q, head.apply(left)}, Pose{head.q, head.apply(right)}};
}

std::optional<WalkableVolume> walkable_volume(const World& world, const scenes::SceneInfo& scene) {
  std::optional<WalkableVolume> box;
  auto grow = [&box](const Vec3& p) {
    if (!box) box = WalkableVolume{p, p};
    box->min = glm::min(box->min, p);
    box->max = glm::max(box->max, p);
  };
  for (ModelId id : world.models()) {
    const auto info = world.info(id);
    if (!info || info->kind != ModelKind::Stationary) continue;
    if (const Mesh* mesh = world.mesh(info->mesh)) {
      for (const Vec3& v : mesh->vertices) grow(info->pose.apply(v));
    }
  }
  if (!box) return std::nullopt;
  const float top = box->max.y;
  box->max.y -= kHeadRadius;
  // Without spawn points ServerCore spawns at the origin at eye height.
  std::vector<Pose> spawns{Pose::translation({0.0f, scenes::kEyeHeight, 0.0f})};
  if (!scene.spawns.empty()) spawns.clear();
  for (const scenes::SpawnPoint& s : scene.spawns) spawns.push_back(s.pose);
  float highest = -std::numeric_limits<float>::infinity();
  for (const Pose& head : spawns) {
    const AvatarPoses a = spawn_poses(head);
    for (const Pose* p : {&a.head, &a.left, &a.right}) grow(p->p);
    highest = std::max(highest, head.p.y);
  }
  // Nothing stationary above the heads (a bare floor, low furniture): no wall to fly over, so
  // headroom; otherwise the walls' top stands, however low.
  if (top <= highest) box->max.y = std::max(box->max.y, highest + kMinHeadroom);
  return box;
}

Result<AvatarMeshes> add_avatar_meshes(World& world) {
  auto head = primitives::ico_sphere(kHeadRadius, 1);
  auto hand = primitives::box({kHandHalf[0], kHandHalf[1], kHandHalf[2]});
  if (!head || !hand) return fail("avatar meshes: " + (head ? hand : head).error().message);
  auto head_id = world.add_mesh("avatar_head", std::move(*head));
  if (!head_id) return std::unexpected(head_id.error());
  auto hand_id_ = world.add_mesh("avatar_hand", std::move(*hand));
  if (!hand_id_) return std::unexpected(hand_id_.error());
  return AvatarMeshes{*head_id, *hand_id_};
}

Result<AvatarIds> add_avatar(World& world, const AvatarMeshes& meshes, const std::string& name,
                             const AvatarPoses& poses, std::uint32_t color) {
  AvatarIds ids;
  const std::array<std::pair<const char*, Part>, 3> parts{
      {{"head", Part::Head}, {"left_hand", Part::LeftHand}, {"right_hand", Part::RightHand}}};
  std::array<ModelId*, 3> out{&ids.head, &ids.left, &ids.right};
  for (std::size_t i = 0; i < parts.size(); ++i) {
    ModelDef def;
    def.name = name + "/" + parts[i].first;
    def.mesh = parts[i].second == Part::Head ? meshes.head : meshes.hand;
    def.kind = ModelKind::Kinematic;
    def.pose = poses[parts[i].second];
    def.material.color = color;
    auto id = world.add_model(def);
    if (!id) {
      remove_avatar(world, ids);
      return fail("avatar '" + name + "': " + id.error().message);
    }
    *out[i] = *id;
  }
  return ids;
}

void remove_avatar(World& world, const AvatarIds& ids) {
  for (ModelId id : ids.all()) {
    if (!id.is_null() && world.valid(id)) {
      if (world.held_by(id)) (void)world.release(id, 0.0f);
      (void)world.remove_model(id);
    }
  }
}

std::optional<RayHit> stationary_between(const World& world, const Vec3& a, const Vec3& b,
                                         std::span<const ModelId> ignore) {
  const Vec3 d = b - a;
  const float len = glm::length(d);
  if (!(len > 1e-6f)) return std::nullopt;
  // One occlusion ray against the stationary models alone answers almost every input: heads in a
  // crowd stand inside each other, and a ray cast among all models hit up to 16 of them per part
  // (48,000 rays a tick at 1,000 clients on eight spawns, 22 ms of the tick's CPU).
  std::array<std::uint8_t, 1> clear{0};
  world.visibility(a, std::span<const Vec3>(&b, 1), clear, QueryFilter{{}, true});
  if (clear[0] != 0) return std::nullopt;
  // Blocked: find the model to name in the refusal. Movable models on the way are skipped
  // (bounded: past 16 of them the refusal names none).
  std::vector<ModelId> skip(ignore.begin(), ignore.end());
  Vec3 origin = a;
  float remaining = len;
  const Vec3 dir = d / len;
  for (int i = 0; i < 16 && remaining > 0; ++i) {
    auto hit = world.raycast(origin, dir, remaining, {skip});
    if (!hit) return std::nullopt;
    const auto info = world.info(hit->model);
    if (info && info->kind == ModelKind::Stationary) return hit;
    skip.push_back(hit->model);
  }
  return RayHit{};
}

InputVerdict check_input(const World& world, const AvatarIds& avatar, const AvatarPoses& last,
                         const AvatarPoses& proposed, float elapsed,
                         const AuthorityLimits& limits) {
  InputVerdict v;
  v.accepted = last;
  const float dt = std::clamp(std::isfinite(elapsed) ? elapsed : 0.0f, 0.0f, limits.max_elapsed);
  const auto ignore = avatar.all();
  auto refuse = [&](Part p, const std::string& why) {
    v.part_ok[std::size_t(p)] = false;
    if (!v.reason.empty()) v.reason += "; ";
    v.reason += std::string(to_string(p)) + ": " + why;
  };
  for (Part p : {Part::Head, Part::LeftHand, Part::RightHand}) {
    const Pose& next = proposed[p];
    const Pose& prev = last[p];
    if (!finite(next.q) || !finite(next.p)) {
      refuse(p, "pose is not finite");
      continue;
    }
    if (std::fabs(next.q.norm() - 1.0f) > limits.unit_tolerance) {
      refuse(p, "rotation is not a unit quaternion");
      continue;
    }
    const float extent = std::max({std::fabs(next.p.x), std::fabs(next.p.y), std::fabs(next.p.z)});
    if (extent > limits.world_extent) {
      refuse(p, "position is outside the world");
      continue;
    }
    if (limits.walkable && !limits.walkable->contains(next.p)) {
      char why[80] = "outside the walkable volume";
      if (next.p.y > limits.walkable->max.y) {
        std::snprintf(why, sizeof why, "above the ceiling of the walkable volume (y %.2f m)",
                      double(limits.walkable->max.y));
      }
      refuse(p, why);
      continue;
    }
    const float speed_limit = p == Part::Head ? limits.max_head_speed : limits.max_hand_speed;
    const float moved = glm::length(next.p - prev.p);
    if (moved > speed_limit * dt + limits.speed_slack) {
      refuse(p, "moves faster than " + std::to_string(int(speed_limit)) + " m/s");
      continue;
    }
    if (p != Part::Head && glm::length(next.p - v.accepted.head.p) > limits.hand_reach) {
      refuse(p, "out of reach of the head");
      continue;
    }
    if (auto hit = stationary_between(world, prev.p, next.p, ignore)) {
      const auto info = world.info(hit->model);
      refuse(p, info ? "passes through '" + std::string(info->name) + "'"
                     : std::string("passes through a stationary model"));
      continue;
    }
    v.accepted[p] = Pose{normalize_fast(next.q), next.p};
  }
  return v;
}

CommandVerdict command_grab(World& world, const AvatarIds& avatar, Part hand, ModelId target,
                            const AuthorityLimits& limits, std::optional<Vec3> accepted_hand) {
  CommandVerdict v = check_reach(world, avatar, hand, target, limits, "grab", accepted_hand);
  if (!v.ok) return v;
  const ModelId h = hand_id(avatar, hand);
  if (auto held = world.held_by(h); held && *held != target) {
    const auto info = world.info(*held);
    return refuse(C::HandFull, "grab: the " + std::string(to_string(hand)) + " already holds '" +
                                   std::string(info ? info->name : "?") + "'");
  }
  // Reach, kind and the hand are checked above: what World::grab still refuses is another
  // holder.
  if (auto r = world.grab(h, target); !r) return refuse(C::HeldByAnother, r.error().message);
  return {true, {}};
}

CommandVerdict command_release(World& world, const AvatarIds& avatar, Part hand,
                               const Vec3& throw_velocity, const AuthorityLimits& limits,
                               std::optional<Vec3> hand_velocity) {
  if (hand == Part::Head) return refuse(C::NoHand, "release: a head has no hand to use");
  const ModelId h = hand_id(avatar, hand);
  const auto body = world.held_by(h);
  if (!body) return refuse(C::HandEmpty, "release: the hand holds nothing");
  if (auto r = world.release(h, limits.max_throw_speed); !r) {
    return refuse(C::Failed, r.error().message);
  }
  const bool thrown = finite(throw_velocity) && glm::length(throw_velocity) > 0;
  if (thrown || (hand_velocity && finite(*hand_velocity))) {
    Vec3 v = thrown ? throw_velocity : *hand_velocity;
    const float speed = glm::length(v);
    if (speed > limits.max_throw_speed) v *= limits.max_throw_speed / speed;
    const auto info = world.info(*body);
    if (info) (void)world.set_velocity(*body, v, info->angular_velocity);
  }
  return {true, {}};
}

CommandVerdict command_push(World& world, const AvatarIds& avatar, Part hand, ModelId target,
                            const Vec3& impulse, const AuthorityLimits& limits,
                            std::optional<Vec3> accepted_hand) {
  if (!finite(impulse)) return refuse(C::NotFinite, "push: impulse is not finite");
  CommandVerdict v = check_reach(world, avatar, hand, target, limits, "push", accepted_hand);
  if (!v.ok) return v;
  Vec3 j = impulse;
  const float m = glm::length(j);
  if (m > limits.max_push_impulse) j *= limits.max_push_impulse / m;
  const auto info = world.info(target);
  if (auto r = world.apply_impulse(target, j, info->pose.p); !r) {
    return refuse(C::Failed, r.error().message);
  }
  return {true, {}};
}

Pose step_towards(const Pose& current, const Pose& goal, float max_step) {
  const float d = glm::length(goal.p - current.p);
  if (!(d > max_step)) return goal;
  const float t = max_step / d;
  return Pose{nlerp(current.q, goal.q, t), current.p + (goal.p - current.p) * t};
}

void HandVelocity::add(std::uint64_t client_time_us, const Vec3& p, double arrived_s) {
  if (!finite(p)) return;
  if (n_ > 0 && client_time_us <= ring_[(head_ + n_ - 1) % kMax].t_us) return;
  arrived_s_ = arrived_s;
  if (n_ == kMax) {
    head_ = (head_ + 1) % kMax;
    --n_;
  }
  ring_[(head_ + n_) % kMax] = {client_time_us, p};
  ++n_;
  // Keep the window (and the newest sample whatever its age).
  while (n_ > 1 && static_cast<float>(client_time_us - ring_[head_].t_us) > window_us_) {
    head_ = (head_ + 1) % kMax;
    --n_;
  }
}

Vec3 HandVelocity::estimate(float max_speed, double now_s) const {
  if (n_ < 2 || (now_s - arrived_s_) * 1e6 > window_us_) return Vec3{0.0f};
  const Sample& first = ring_[head_];
  const Sample& last = ring_[(head_ + n_ - 1) % kMax];
  if (last.t_us - first.t_us < 5000) return Vec3{0.0f};
  // Least squares p = a + v t, t in seconds from the first sample (doubles: microsecond
  // clocks in the 1e12 range do not fit a float).
  double st = 0, stt = 0;
  glm::dvec3 sp{0.0}, stp{0.0};
  for (std::size_t i = 0; i < n_; ++i) {
    const Sample& s = ring_[(head_ + i) % kMax];
    const double t = static_cast<double>(s.t_us - first.t_us) * 1e-6;
    const glm::dvec3 p{s.p};
    st += t;
    stt += t * t;
    sp += p;
    stp += t * p;
  }
  const double n = static_cast<double>(n_);
  const double den = n * stt - st * st;
  if (den <= 0) return Vec3{0.0f};
  Vec3 v{(n * stp - st * sp) / den};
  const float speed = glm::length(v);
  if (speed > max_speed) v *= max_speed / speed;
  return v;
}

}  // namespace vw::server
