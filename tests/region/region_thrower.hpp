#pragma once
// A scripted thrower for the region tests (the C++ client library, not vwbots): in a room of the
// large world beside a door in a region border, it walks to a movable body in the cells nearest
// the door, crouches, grabs it, stands up, carries it onto the door line and throws it flat
// through the door into the neighbouring region; then the next body, up to a count. It records
// the poses every thrown body is shown at (by server tick) so that the test can check that a
// body crossing a border moves continuously and stays above the floor.
//
// Every motion stays inside the server's limits (docs/PROTOCOL.md, "Authority"): the head walks
// at 2 m/s above the stacks (1.6 m; the stacks are at most 1.25 m), the hands move at 3 m/s and
// stay within 1.2 m of the head, the throw is 5 m/s (the limit is 10 m/s).
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "vw/client/connection.hpp"
#include "vw/client/motion.hpp"
#include "vw/geometry/quaternion.hpp"
#include "vw/world/scenes.hpp"
#include "vw/world/world.hpp"

namespace vwtest {

// Head and right hand moved towards goals at bounded speeds; the left hand rides beside the head.
class GoalMotion final : public vw::client::PoseSource {
 public:
  explicit GoalMotion(const vw::Pose& spawn) {
    pose_ = vw::client::spawn_avatar(spawn);
    head_goal_ = spawn.p;
    look_goal_ = spawn.q;
    hand_offset_ = vw::Vec3(0.25f, -0.1f, -0.3f);  // raised: clear of the stacks while walking
  }
  vw::client::AvatarPose sample(double t) override {
    const float dt = started_ ? std::clamp(static_cast<float>(t - t_), 0.0f, 0.1f) : 0.0f;
    started_ = true;
    t_ = t;
    pose_.head.p = toward(pose_.head.p, head_goal_, kHeadSpeed * dt);
    const float a = vw::angle_between(pose_.head.q, look_goal_);
    pose_.head.q =
        a <= kTurnRate * dt ? look_goal_ : vw::slerp(pose_.head.q, look_goal_, kTurnRate * dt / a);
    const vw::Vec3 hand_goal = hand_goal_ ? *hand_goal_ : pose_.head.apply(hand_offset_);
    pose_.right.p = toward(pose_.right.p, hand_goal, kHandSpeed * dt);
    pose_.right.q = pose_.head.q;
    pose_.left = {pose_.head.q, pose_.head.apply(vw::Vec3(-0.25f, -0.1f, -0.3f))};
    return pose_;
  }
  // Head to `head` facing `look`; the right hand to `hand` (none: beside the head).
  void go(const vw::Vec3& head, const vw::Quat& look, std::optional<vw::Vec3> hand) {
    head_goal_ = head;
    look_goal_ = look;
    hand_goal_ = hand;
  }
  bool arrived() const {
    return started_ && glm::length(pose_.head.p - head_goal_) < 1e-3f &&
           (!hand_goal_ || glm::length(pose_.right.p - *hand_goal_) < 1e-3f);
  }
  const vw::client::AvatarPose& pose() const { return pose_; }

 private:
  static constexpr float kHeadSpeed = 2.0f, kHandSpeed = 3.0f, kTurnRate = 2.0f;
  static vw::Vec3 toward(const vw::Vec3& from, const vw::Vec3& to, float step) {
    const vw::Vec3 d = to - from;
    const float len = glm::length(d);
    return len <= step ? to : from + d * (step / len);
  }
  vw::client::AvatarPose pose_{};
  vw::Vec3 head_goal_{0}, hand_offset_{0};
  vw::Quat look_goal_{};
  std::optional<vw::Vec3> hand_goal_;
  bool started_ = false;
  double t_ = 0;
};

// Facing the horizontal direction (dx, dz), pitched by `pitch` (negative: down).
inline vw::Quat facing(float dx, float dz, float pitch = 0) {
  // R_y(yaw) takes -z to (-sin yaw, 0, -cos yaw).
  return vw::from_unit_axis_angle({0, 1, 0}, std::atan2(-dx, -dz)) *
         vw::from_unit_axis_angle({1, 0, 0}, pitch);
}

// Throwers sharing a door take turns (two bodies thrown at once along the door line meet in
// the doorway): thrower `next` may throw once the last body thrown has had 0.8 s to land.
struct ThrowTurns {
  std::size_t next = 0, throwers = 1;
  std::int64_t last_us = 0;
  bool mine(std::size_t who, std::int64_t now) const {
    return who == next && now - last_us > 800'000;
  }
  void thrown(std::int64_t now) {
    next = (next + 1) % throwers;
    last_us = now;
  }
};

class Thrower {
 public:
  struct Shown {  // a thrown body's pose as this thrower's session showed it
    std::uint32_t tick;
    int port;  // the server showing it (ticks are that server's)
    vw::Vec3 p;
    std::int64_t at_us;  // when this thrower's tick first saw that server tick
  };
  struct Thrown {
    std::string name;
    vw::Vec3 from;  // where it was picked up
  };

  // In `room` (its centre on the floor), throwing through the door at room.x + side * 6.1
  // (side +1: east, -1: west); `home_port`: the TCP port of the region server owning the room.
  // `route`: head waypoints from the spawn into the room first (through a door: a crossing).
  Thrower(const vw::World& world, vw::Vec3 room, float side, int home_port, int throws,
          std::vector<vw::Vec3> route = {})
      : room_(room),
        side_(side),
        home_port_(home_port),
        throws_left_(throws),
        route_(std::move(route)) {
    // The cells beside the aisle nearest the door: 5.2 m and 4.6 m from the centre along x,
    // 1.6 m to either side of the door line.
    for (vw::ModelId id : world.models()) {
      const auto info = world.info(id);
      if (!info || info->kind != vw::ModelKind::Dynamic) continue;
      const vw::Vec3 d = info->pose.p - room;
      const float along = d.x * side;
      const bool near_door = std::abs(along - 5.2f) < 0.1f || std::abs(along - 4.6f) < 0.1f;
      if (near_door && std::abs(std::abs(d.z) - 1.6f) < 0.1f) {
        candidates_.push_back({std::string(info->name), info->pose.p});
      }
    }
    // Nearest the door first, the top of a stack before the body under it.
    std::sort(candidates_.begin(), candidates_.end(), [&](const Thrown& a, const Thrown& b) {
      if (std::abs(a.from.x - b.from.x) > 0.1f) return a.from.x * side > b.from.x * side;
      if (std::abs(a.from.z - b.from.z) > 0.1f) return a.from.z < b.from.z;
      return a.from.y > b.from.y;
    });
  }

  std::size_t candidates() const { return candidates_.size(); }
  const std::vector<Thrown>& thrown() const { return thrown_; }
  const std::map<std::string, std::vector<Shown>>& shown() const { return shown_; }
  std::uint64_t grabs_refused() const { return grabs_refused_; }
  std::uint64_t corrections() const { return corrections_; }
  bool done() const { return throws_left_ == 0 || state_ == State::OutOfBodies; }
  // Every body thrown by any thrower: each thrower records how its session shows them all.
  void watch(const std::vector<std::string>* names) { watched_ = names; }
  // Throws only in its turn, as thrower `who` of `turns` (none: whenever ready).
  void take_turns(ThrowTurns* turns, std::size_t who) {
    turns_ = turns;
    who_ = who;
  }

  // On the connection's tick (Connection::set_on_tick).
  void tick(vw::client::Connection& c, std::int64_t now) {
    auto& s = c.session();
    if (!s.streaming()) return;
    if (!motion_) {
      motion_ = std::make_shared<GoalMotion>(s.spawn());
      s.set_pose_source(motion_);
    }
    for (const auto& r : s.take_command_results()) {
      if (r.kind == vw::proto::CommandKind::Grab) {
        ++grabs_refused_;
        grab_refused_ = true;
      }
    }
    for (const auto& e : s.take_events())
      corrections_ += e.kind == vw::client::EventKind::Corrected;
    record(c, now);
    const double t = static_cast<double>(now - since_) * 1e-6;
    auto to = [&](State next) {
      state_ = next;
      since_ = now;
    };
    // Beside the door line (a body thrown back through the door flies along it), the hand on it.
    const vw::Vec3 door_head{room_.x + side_ * 4.3f, 1.6f, room_.z + 0.6f};
    const vw::Vec3 door_hand{room_.x + side_ * 4.85f, 1.7f, room_.z};
    switch (state_) {
      case State::Route:
        if (motion_->arrived()) {
          if (next_waypoint_ < route_.size()) {
            const vw::Vec3 w = route_[next_waypoint_++];
            const vw::Vec3 d = w - motion_->pose().head.p;
            motion_->go(w, facing(d.x, d.z), std::nullopt);
          } else if (c.server().port == home_port_) {
            to(State::Choose);
          }
        }
        break;
      case State::Choose: {
        if (done()) break;
        const auto pick = choose(s);
        if (!pick) {
          state_ = State::OutOfBodies;
          break;
        }
        target_ = *pick;
        const vw::Vec3 at = s.latest_pose(target_id_)->p;
        const float away = at.z > room_.z ? -1.0f : 1.0f;  // from the body towards the aisle
        hand_ = at + vw::Vec3(0, radius_ + 0.08f, 0);
        const vw::Vec3 head{at.x, std::max(0.95f, hand_.y + 0.55f), at.z + away * 0.45f};
        // First above the crouch point, standing, then down to it (the hand over the body).
        crouch_ = head;
        motion_->go({head.x, 1.6f, head.z}, facing(0, -away, -0.35f), std::nullopt);
        to(State::Approach);
        break;
      }
      case State::Approach:
        if (motion_->arrived()) {
          motion_->go(crouch_, facing(0, hand_.z > crouch_.z ? 1.0f : -1.0f, -0.35f), hand_);
          to(State::Reach);
        } else if (t > 6) {
          to(State::Choose);
        }
        break;
      case State::Reach:
        if (motion_->arrived() && t > 0.2) {
          grab_refused_ = false;
          if (s.grab(vw::proto::Hand::Right, target_id_, now)) to(State::Grabbed);
        } else if (t > 4) {
          to(State::Choose);
        }
        break;
      case State::Grabbed:  // a refusal comes back within a round trip (TCP)
        if (grab_refused_) {
          to(State::Choose);
        } else if (t > 0.4) {
          motion_->go({crouch_.x, 1.6f, crouch_.z}, motion_->pose().head.q,
                      vw::Vec3(hand_.x, 1.75f, hand_.z));
          to(State::Lift);
        }
        break;
      case State::Lift:
        if (motion_->arrived()) {
          motion_->go(door_head, facing(side_, 0), door_hand);
          to(State::Carry);
        }
        break;
      case State::Carry:
        if (motion_->arrived() && t > 0.3 && (!turns_ || turns_->mine(who_, now))) {
          if (s.release(vw::proto::Hand::Right, vw::Vec3(side_ * 5.0f, 0, 0), now)) {
            thrown_.push_back(target_);
            --throws_left_;
            if (turns_) turns_->thrown(now);
          }
          motion_->go(door_head, facing(side_, 0), std::nullopt);
          to(State::Choose);
        }
        break;
      case State::OutOfBodies:
        break;
    }
  }

 private:
  enum class State { Route, Choose, Approach, Reach, Grabbed, Lift, Carry, OutOfBodies };

  // The next candidate still where the world put it (nothing took it), with nothing on it.
  std::optional<Thrown> choose(const vw::client::ClientSession& s) {
    while (next_candidate_ < candidates_.size()) {
      const Thrown& c = candidates_[next_candidate_++];
      const auto id = s.find_model(c.name);
      const auto at = id ? s.latest_pose(*id) : std::nullopt;
      if (!at || glm::length(at->p - c.from) > 0.2f) continue;
      target_id_ = *id;
      radius_ = c.name.find("_ball_") != std::string::npos ? 0.15f : 0.26f;
      return c;
    }
    return std::nullopt;
  }

  void record(const vw::client::Connection& c, std::int64_t now_us) {
    const auto& s = c.session();
    const auto tick = s.latest_tick();
    if (!watched_ || !tick || (tick == last_tick_ && c.server().port == last_port_)) return;
    last_tick_ = *tick;
    last_port_ = c.server().port;
    for (const auto& name : *watched_) {
      // As received (none while the server does not stream it), not the catalogue's pose.
      const auto id = s.find_model(name);
      const auto p = id ? s.received_pose(s.models().at(*id).entity) : std::nullopt;
      if (p) shown_[name].push_back({*tick, c.server().port, p->p, now_us});
    }
  }

  vw::Vec3 room_;
  float side_;
  int home_port_;
  int throws_left_;
  std::vector<vw::Vec3> route_;
  std::size_t next_waypoint_ = 0;
  std::vector<Thrown> candidates_, thrown_;
  std::size_t next_candidate_ = 0;
  State state_ = State::Route;
  std::int64_t since_ = 0;
  std::shared_ptr<GoalMotion> motion_;
  Thrown target_;
  std::uint64_t target_id_ = 0;
  float radius_ = 0.26f;
  vw::Vec3 hand_{0}, crouch_{0};
  bool grab_refused_ = false;
  std::uint64_t grabs_refused_ = 0, corrections_ = 0;
  const std::vector<std::string>* watched_ = nullptr;
  ThrowTurns* turns_ = nullptr;
  std::size_t who_ = 0;
  std::map<std::string, std::vector<Shown>> shown_;
  std::uint32_t last_tick_ = 0;
  int last_port_ = 0;
};

}  // namespace vwtest
