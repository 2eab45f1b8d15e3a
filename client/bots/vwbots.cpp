// vwbots: N full clients in one process for load tests. Each bot walks a circle near its spawn,
// looks around, reaches with its hands, and now and then grabs a nearby body and throws it.
// Bots join at a ramp on one or two I/O threads (one context each); the run is bounded by
// --duration. With --directory (region servers' HTTP addresses), a bot whose server dies finds
// its region again through GET /directory and joins the server now serving it (a new avatar).
// Prints a summary table, writes a JSON report, and exits 1 when a threshold flag is broken (each
// named), 2 on bad arguments.
#include <sys/resource.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <thread>
#include <unordered_map>
#include <vector>

#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>

#include "vw/client/connection.hpp"
#include "vw/client/motion.hpp"
#include "vw/geometry/quaternion.hpp"
#include "vw/net/token.hpp"

namespace {

using namespace std::chrono_literals;

std::uint64_t wall_seconds() {
  return static_cast<std::uint64_t>(std::chrono::duration_cast<std::chrono::seconds>(
                                        std::chrono::system_clock::now().time_since_epoch())
                                        .count());
}
using vw::client::Connection;
using vw::client::IoContext;

struct Args {
  std::string server = "127.0.0.1:7777";
  int bots = 10;
  double duration = 10;
  double rate = 60;
  double ramp = -1;  // default: 100 joins per second, at most half the duration
  int threads = 1;
  std::string report;
  bool tcp_only = false;
  bool still = false;  // bots stand at their spawn and grab nothing (a still world's cost)
  std::optional<double> max_p99_ms, max_kbps, min_snapshot_rate;
  int max_drops = 0;  // a run in which any bot failed to join or was dropped did not pass
  std::optional<int> min_grabs;
  std::string auth_key;   // each bot mints its own connect token with it (a closed server)
  std::string directory;  // region servers' HTTP HOST:PORT,...: come back after a server dies
};

// ---- the grab-and-throw script ----
//
// Every few seconds a bot picks a dynamic body near its head that it knows from the catalogue
// and the snapshots, walks its head there at walking speed (crouching: the body lies low),
// brings its right hand just above the body's bounding sphere (the server grabs within
// AuthorityLimits::grab_reach = 0.3 m of it, in sight of the head), sends Grab, stands up with
// it for a second, throws it (Release with a velocity) and walks back to its wander circle.
// Every motion stays far inside the server's limits (head 10 m/s, hands 20 m/s, hands within
// 1.2 m of the head, nothing through stationary models), so the script earns no corrections:
// the head walks at 1.4 m/s and turns at 2 rad/s, the hands move at most 3 m/s, and a body is
// only chosen when the walk, the reach and the line of sight miss every stationary model's box.
//
// The server answers a refused command with a CommandResult (its sequence and a code) and says
// nothing when it obeys (docs/PROTOCOL.md); commands go over TCP, so a grab not refused by the
// time the bot throws (a second later) was accepted. The held body also follows the hand in
// the snapshots, which the bot checks ("carried").

constexpr float kWalkSpeed = 1.4f;     // m/s: the head, walking to a body and back
constexpr float kTurnRate = 2.0f;      // rad/s: the head turning towards where it walks
constexpr float kHandSpeed = 3.0f;     // m/s: the hands at most
constexpr float kSearchRadius = 3.0f;  // m, horizontally from the head: bodies considered
constexpr float kApproach = 0.45f;     // m, horizontally: where the head stops from the body
constexpr float kHandAbove = 0.08f;    // m: the hand above the body's bounding sphere
constexpr float kMinHeadY = 0.95f;     // m: the lowest crouch
constexpr float kStandY = 1.6f;        // m: standing up with the body
constexpr float kLookDown = -0.35f;    // rad: pitch while reaching

vw::Vec3 move_toward(const vw::Vec3& from, const vw::Vec3& to, float step) {
  const vw::Vec3 d = to - from;
  const float len = glm::length(d);
  if (len <= step || len <= 0) return to;
  return from + d * (step / len);
}

vw::Quat turn_toward(const vw::Quat& from, const vw::Quat& to, float max_angle) {
  const float a = vw::angle_between(from, to);
  if (a <= max_angle) return to;
  return vw::slerp(from, to, max_angle / a);
}

vw::Quat yaw_pitch(float yaw, float pitch) {
  return vw::from_unit_axis_angle({0, 1, 0}, yaw) * vw::from_unit_axis_angle({1, 0, 0}, pitch);
}

// The bot's own head and hands: the wander script (ScriptedMotion), or, while it fetches a
// body, a walk to a goal at walking speed. The hands are rate limited in every mode, so that
// switching between the two never jumps.
class BotMotion final : public vw::client::PoseSource {
 public:
  BotMotion(const vw::Pose& spawn, std::uint64_t seed) : wander_(spawn, seed) {}

  vw::client::AvatarPose sample(double t) override {
    const float dt = started_ ? std::clamp(static_cast<float>(t - t_), 0.0f, 0.1f) : 0.0f;
    t_ = t;
    const vw::client::AvatarPose w = wander_.sample(t);
    if (!started_) {
      started_ = true;
      out_ = w;
      return out_;
    }
    vw::Vec3 want_left = w.left.p, want_right = w.right.p;
    if (mode_ == Mode::Wander) {
      out_.head = w.head;
    } else {
      const bool back = mode_ == Mode::Return;
      const vw::Vec3 goal = back ? w.head.p : goal_;
      const vw::Quat look = back ? w.head.q : look_;
      out_.head.p = move_toward(out_.head.p, goal, kWalkSpeed * dt);
      out_.head.q = turn_toward(out_.head.q, look, kTurnRate * dt);
      if (back && out_.head.p == goal && vw::angle_between(out_.head.q, look) < 1e-4f) {
        out_.head = w.head;
        mode_ = Mode::Wander;
      }
      const vw::client::AvatarPose base = vw::client::spawn_avatar(out_.head);
      want_left = base.left.p;
      want_right = hand_goal_ ? *hand_goal_ : base.right.p;
    }
    out_.left = {out_.head.q, move_toward(out_.left.p, want_left, kHandSpeed * dt)};
    out_.right = {out_.head.q, move_toward(out_.right.p, want_right, kHandSpeed * dt)};
    return out_;
  }

  // Walk the head to `goal`, turning to `look`; the right hand to `hand` (or its rest place).
  void go(const vw::Vec3& goal, const vw::Quat& look, std::optional<vw::Vec3> hand) {
    mode_ = Mode::Go;
    goal_ = goal;
    look_ = look;
    hand_goal_ = hand;
  }
  void set_hand(std::optional<vw::Vec3> hand) { hand_goal_ = hand; }
  void wander() {
    if (mode_ != Mode::Wander) mode_ = Mode::Return;
    hand_goal_.reset();
  }
  bool wandering() const { return mode_ == Mode::Wander; }
  bool arrived() const { return mode_ == Mode::Go && out_.head.p == goal_; }
  const vw::client::AvatarPose& pose() const { return out_; }

 private:
  enum class Mode : std::uint8_t { Wander, Go, Return };
  vw::client::ScriptedMotion wander_;
  Mode mode_ = Mode::Wander;
  bool started_ = false;
  double t_ = 0;
  vw::client::AvatarPose out_{};
  vw::Vec3 goal_{0};
  vw::Quat look_ = vw::Quat::identity();
  std::optional<vw::Vec3> hand_goal_;
};

enum class Grab : std::uint8_t { Idle, Approach, Reach, Hold, Return };

struct GrabCounts {
  std::uint64_t attempts = 0;  // a body was chosen and walked to
  std::uint64_t aborted = 0;   // given up before the grab: the three reasons below
  std::uint64_t moved = 0;     // the body moved (pushed, or taken by another bot)
  std::uint64_t slow = 0;      // the walk or the reach took too long
  std::uint64_t unseen = 0;    // something (another avatar, a body) came into the line of sight
  std::uint64_t sent = 0, refused = 0, accepted = 0, carried = 0;
  std::uint64_t throws = 0, throws_refused = 0;
  void add(const GrabCounts& o) {
    attempts += o.attempts;
    aborted += o.aborted;
    moved += o.moved;
    slow += o.slow;
    unseen += o.unseen;
    sent += o.sent;
    refused += o.refused;
    accepted += o.accepted;
    carried += o.carried;
    throws += o.throws;
    throws_refused += o.throws_refused;
  }
};

struct Box {
  vw::Vec3 lo{0}, hi{0};
};

struct Bot {
  int index = 0;
  std::unique_ptr<Connection> conn;
  std::shared_ptr<BotMotion> motion;
  std::shared_ptr<vw::client::FixedMotion> motion_still;  // --still
  std::int64_t start_at_us = 0;
  bool started = false, joined = false, dropped = false, failed = false;
  std::int64_t joined_us = 0, ended_us = 0, connect_started_us = 0;
  // Refused with "retry shortly" (the server's handshake pool was full): tried again later.
  int join_retries = 0;
  std::uint64_t reconnects = 0;                      // through the directory, after its server died
  std::vector<std::unique_ptr<Connection>> refused;  // kept until the end: handlers may be queued
  std::string error;
  vw::client::SessionStats stats;
  std::uint64_t commands_rejected = 0, corrections = 0;
  std::map<std::string, std::uint64_t> refusals;            // by CommandResult code
  std::map<std::string, std::uint64_t> correction_reasons;  // by reason, shortened
  // The grab-and-throw script.
  Grab grab = Grab::Idle;
  GrabCounts counts;
  std::int64_t grab_since_us = 0, next_grab_us = 0;
  std::uint64_t rng = 0;      // picks among the candidate bodies
  bool last_thrown = false;   // the last walk ended in a throw (else: try again soon)
  bool grab_refused = false;  // a CommandResult about the outstanding grab arrived
  std::uint64_t target = 0;
  float target_radius = 0;
  vw::Vec3 target_start{0}, grab_at{0};
  std::vector<Box> stationary;  // world boxes of the stationary models, once their meshes came
  bool stationary_ready = false;
  std::unordered_map<const vw::Mesh*, float> radius;  // bounding sphere about the model origin
};

double seconds(std::int64_t us) {
  return static_cast<double>(us) * 1e-6;
}

// "command 12: grab: model 'box_03' is out of reach" -> "grab: out of reach".
std::string reason_key(const std::string& reason) {
  std::string r = reason;
  if (r.rfind("command ", 0) == 0) {
    if (auto c = r.find(": "); c != std::string::npos) r = r.substr(c + 2);
  }
  for (;;) {  // drop quoted names
    const auto a = r.find('\'');
    if (a == std::string::npos) break;
    const auto b = r.find('\'', a + 1);
    if (b == std::string::npos) break;
    r.erase(a, b - a + 1);
  }
  if (r.size() > 48) r.resize(48);
  return r;
}

float mesh_radius(Bot& b, const vw::client::Model& m) {
  if (!m.mesh) return 0.3f;
  auto [it, fresh] = b.radius.try_emplace(m.mesh.get(), 0.0f);
  if (fresh) it->second = vw::origin_radius(*m.mesh);
  return it->second;
}

// The stationary models' world boxes, from the catalogue poses and meshes (they never move).
bool load_stationary(Bot& b, const vw::client::ClientSession& s) {
  if (b.stationary_ready) return true;
  std::vector<Box> boxes;
  for (const auto& [id, m] : s.models()) {
    if (m.kind != vw::proto::ModelKind::Stationary) continue;
    if (!m.mesh) return false;
    Box box{vw::Vec3(1e30f), vw::Vec3(-1e30f)};
    for (const vw::Vec3& v : m.mesh->vertices) {
      const vw::Vec3 p = m.catalogue_pose.apply(v);
      box.lo = glm::min(box.lo, p);
      box.hi = glm::max(box.hi, p);
    }
    boxes.push_back(box);
  }
  b.stationary = std::move(boxes);
  b.stationary_ready = true;
  return true;
}

// Whether the segment a-b passes within `pad` of a box (slab test on the padded box).
bool segment_hits(const Box& box, const vw::Vec3& a, const vw::Vec3& b, float pad) {
  const vw::Vec3 lo = box.lo - vw::Vec3(pad), hi = box.hi + vw::Vec3(pad);
  const vw::Vec3 d = b - a;
  float t0 = 0, t1 = 1;
  for (int k = 0; k < 3; ++k) {
    if (std::fabs(d[k]) < 1e-9f) {
      if (a[k] < lo[k] || a[k] > hi[k]) return false;
      continue;
    }
    float u = (lo[k] - a[k]) / d[k], v = (hi[k] - a[k]) / d[k];
    if (u > v) std::swap(u, v);
    t0 = std::max(t0, u);
    t1 = std::min(t1, v);
    if (t0 > t1) return false;
  }
  return true;
}

bool clear_of_stationary(const Bot& b, const vw::Vec3& x, const vw::Vec3& y, float pad) {
  return std::none_of(b.stationary.begin(), b.stationary.end(),
                      [&](const Box& box) { return segment_hits(box, x, y, pad); });
}

struct Plan {
  std::uint64_t target = 0;
  float radius = 0;
  vw::Vec3 at{0}, head{0}, hand{0};
  vw::Quat look = vw::Quat::identity();
};

// Whether the segment from the head to the target misses every other body and avatar the bot
// knows of (their bounding spheres, at their newest poses): the server's line-of-sight rule.
bool in_sight(Bot& b, const vw::client::ClientSession& s, const vw::Vec3& eye, std::uint64_t target,
              const vw::Vec3& at) {
  const auto& own = s.avatar_ids();
  const vw::Vec3 d = at - eye;
  const float len2 = std::max(glm::dot(d, d), 1e-6f);
  for (const auto& [id, m] : s.models()) {
    if (m.kind == vw::proto::ModelKind::Stationary || id == target) continue;
    if (std::find(own.begin(), own.end(), id) != own.end()) continue;
    auto p = s.latest_pose(id);
    if (!p) continue;
    const float u = std::clamp(glm::dot(p->p - eye, d) / len2, 0.0f, 1.0f);
    if (glm::length(eye + u * d - p->p) < mesh_radius(b, m) + 0.05f) return false;
  }
  return true;
}

vw::Vec3 hand_goal_for(const vw::Vec3& body, float radius) {
  return body + vw::Vec3(0, radius + kHandAbove, 0);
}

// The nearest body the bot can walk to, reach and see without touching a stationary model or
// another body on the way (as far as the bot can tell from the poses it has).
std::optional<Plan> choose_target(Bot& b, const vw::client::ClientSession& s) {
  if (!load_stationary(b, s)) return std::nullopt;
  const vw::client::AvatarPose& me = b.motion->pose();
  struct Near {
    std::uint64_t id;
    vw::Vec3 p;
    float r, d;
  };
  std::vector<Near> near, others;  // dynamic bodies; other avatars (and turntables)
  const auto& own = s.avatar_ids();
  for (const auto& [id, m] : s.models()) {
    if (m.kind == vw::proto::ModelKind::Stationary) continue;
    if (std::find(own.begin(), own.end(), id) != own.end()) continue;
    auto p = s.latest_pose(id);
    if (!p) continue;
    const float d = glm::length(vw::Vec2(p->p.x - me.head.p.x, p->p.z - me.head.p.z));
    if (d > kSearchRadius + 1.0f) continue;
    (m.kind == vw::proto::ModelKind::Dynamic ? near : others)
        .push_back({id, p->p, mesh_radius(b, m), d});
  }
  std::sort(near.begin(), near.end(), [](const Near& x, const Near& y) { return x.d < y.d; });
  std::vector<Plan> plans;
  for (const Near& c : near) {
    if (c.d > kSearchRadius) break;
    if (c.p.y > 1.3f || c.p.y < 0.0f) continue;
    vw::Vec3 away{me.head.p.x - c.p.x, 0, me.head.p.z - c.p.z};
    if (glm::length(away) < 1e-3f) away = {0, 0, 1};
    away = glm::normalize(away);
    Plan plan;
    plan.target = c.id;
    plan.radius = c.r;
    plan.at = c.p;
    plan.hand = hand_goal_for(c.p, c.r);
    plan.head = c.p + kApproach * away;
    plan.head.y = std::max(kMinHeadY, plan.hand.y + 0.55f);
    // Face the body: R_y(yaw) takes -z to (-sin yaw, 0, -cos yaw).
    plan.look = yaw_pitch(std::atan2(away.x, away.z), kLookDown);
    const vw::Vec3 stand{plan.head.x, kStandY, plan.head.z};
    if (!clear_of_stationary(b, me.head.p, plan.head, 0.25f) ||
        !clear_of_stationary(b, plan.head, stand, 0.25f) ||
        !clear_of_stationary(b, plan.head, plan.hand, 0.15f) ||
        !clear_of_stationary(b, plan.head, c.p, 0.0f)) {
      continue;
    }
    // The hands follow the head (the right one then reaches): neither may pass through a table,
    // a shelf or a wall on the way down or up.
    const vw::client::AvatarPose crouch = vw::client::spawn_avatar({plan.look, plan.head});
    const vw::client::AvatarPose up =
        vw::client::spawn_avatar({yaw_pitch(std::atan2(away.x, away.z), 0), stand});
    constexpr float kHandPad = 0.12f;
    if (!clear_of_stationary(b, me.left.p, crouch.left.p, kHandPad) ||
        !clear_of_stationary(b, crouch.left.p, up.left.p, kHandPad) ||
        !clear_of_stationary(b, me.right.p, crouch.right.p, kHandPad) ||
        !clear_of_stationary(b, crouch.right.p, plan.hand, kHandPad) ||
        !clear_of_stationary(b, plan.hand, up.right.p, kHandPad)) {
      continue;
    }
    // Room above the body for the hand, and for the head where it stops.
    const bool crowded = std::any_of(near.begin(), near.end(), [&](const Near& o) {
      if (o.id == c.id) return false;
      return glm::length(o.p - plan.hand) < o.r + 0.12f ||
             glm::length(o.p - plan.head) < o.r + 0.25f;
    });
    if (crowded) continue;
    // The server grabs only what the head sees: no other body or avatar on the line of sight.
    auto blocks = [&](const Near& o) {
      if (o.id == c.id) return false;
      const vw::Vec3 d = c.p - plan.head;
      const float u = std::clamp(glm::dot(o.p - plan.head, d) / glm::dot(d, d), 0.0f, 1.0f);
      return glm::length(plan.head + u * d - o.p) < o.r + 0.05f;
    };
    if (std::any_of(near.begin(), near.end(), blocks) ||
        std::any_of(others.begin(), others.end(), blocks)) {
      continue;
    }
    plans.push_back(plan);
    if (plans.size() == 6) break;
  }
  if (plans.empty()) return std::nullopt;
  // One of the nearest few at random: bots sharing a spawn point do not all walk to one body.
  b.rng = b.rng * 6364136223846793005ull + 1442695040888963407ull;
  return plans[(b.rng >> 33) % plans.size()];
}

void note_events(Bot& b, vw::client::ClientSession& s) {
  for (const auto& r : s.take_command_results()) {
    ++b.commands_rejected;
    const char* code = vw::proto::EnumNameCommandCode(r.code);
    ++b.refusals[*code != 0 ? code : "unknown code " + std::to_string(static_cast<int>(r.code))];
    if (r.kind == vw::proto::CommandKind::Grab) {
      ++b.counts.refused;
      b.grab_refused = true;
    } else if (r.kind == vw::proto::CommandKind::Release) {
      ++b.counts.throws_refused;
    }
  }
  for (const auto& e : s.take_events()) {
    if (e.kind == vw::client::EventKind::Corrected) {
      ++b.corrections;
      ++b.correction_reasons[reason_key(e.reason)];
    }
  }
}

float yaw_of(const vw::Pose& head) {
  const vw::Vec3 f = head.apply_direction({0, 0, -1});
  return std::atan2(-f.x, -f.z);
}

// Runs on the bot's I/O thread at its input rate.
void bot_tick(Bot& b, Connection& c, std::int64_t now) {
  auto& s = c.session();
  note_events(b, s);
  const double t = seconds(now - b.grab_since_us);
  auto to = [&](Grab g) {
    b.grab = g;
    b.grab_since_us = now;
  };
  auto give_up = [&](std::uint64_t GrabCounts::*why) {
    b.last_thrown = false;
    ++b.counts.aborted;
    ++(b.counts.*why);
    b.motion->wander();
    to(Grab::Return);
  };
  std::optional<vw::Pose> target;
  if (b.grab != Grab::Idle && b.grab != Grab::Return) target = s.latest_pose(b.target);
  switch (b.grab) {
    case Grab::Idle: {
      if (b.next_grab_us == 0) b.next_grab_us = now + 1'500'000 + (b.index % 10) * 150'000;
      if (now < b.next_grab_us || !b.motion->wandering()) break;
      auto plan = choose_target(b, s);
      if (!plan) {
        b.next_grab_us = now + 1'000'000;
        break;
      }
      ++b.counts.attempts;
      b.target = plan->target;
      b.target_radius = plan->radius;
      b.target_start = plan->at;
      b.motion->go(plan->head, plan->look, std::nullopt);
      to(Grab::Approach);
      break;
    }
    case Grab::Approach:
      if (!target || glm::length(target->p - b.target_start) > 0.2f) {
        give_up(&GrabCounts::moved);
      } else if (t > 5) {
        give_up(&GrabCounts::slow);
      } else if (b.motion->arrived()) {
        b.motion->set_hand(hand_goal_for(target->p, b.target_radius));
        to(Grab::Reach);
      }
      break;
    case Grab::Reach: {
      if (!target || glm::length(target->p - b.target_start) > 0.2f) {
        give_up(&GrabCounts::moved);
        break;
      }
      const vw::Vec3 hand = hand_goal_for(target->p, b.target_radius);
      b.motion->set_hand(hand);
      const bool there = glm::length(b.motion->pose().right.p - hand) < 0.02f && t > 0.1;
      const bool seen = there && in_sight(b, s, b.motion->pose().head.p, b.target, target->p);
      if (t > 2) {
        give_up(there ? &GrabCounts::unseen : &GrabCounts::slow);
        break;
      }
      // The server judges the grab against the hand it has (its snapshots show it): when the
      // server runs late, wait for it to catch up (at most 1.5 s).
      const auto server_hand = s.latest_pose(s.avatar_ids()[2]);
      const bool server_there =
          server_hand && glm::length(server_hand->p - target->p) - b.target_radius < 0.25f;
      if (seen && (server_there || t > 1.5)) {
        b.grab_refused = false;
        if (s.grab(vw::proto::Hand::Right, b.target, now)) {
          ++b.counts.sent;
          b.grab_at = target->p;
          // Stand up with it, the hand at its rest place in front of the head.
          const vw::client::AvatarPose& me = b.motion->pose();
          b.motion->go({me.head.p.x, kStandY, me.head.p.z}, yaw_pitch(yaw_of(me.head), 0),
                       std::nullopt);
          to(Grab::Hold);
        } else {
          give_up(&GrabCounts::slow);  // the client's command rate limit
        }
      }
      break;
    }
    case Grab::Hold:
      if (t < 1.0) break;
      b.last_thrown = !b.grab_refused;
      if (!b.grab_refused) {
        ++b.counts.accepted;
        if (target && target->p.y > b.grab_at.y + 0.1f) ++b.counts.carried;
        const vw::Pose head = b.motion->pose().head;
        vw::Vec3 fwd = head.apply_direction({0, 0, -1});
        fwd.y = 0;
        fwd = glm::length(fwd) > 1e-3f ? glm::normalize(fwd) : vw::Vec3(0, 0, -1);
        if (s.release(vw::proto::Hand::Right, 3.0f * fwd + vw::Vec3(0, 2, 0), now)) {
          ++b.counts.throws;
        }
      }
      b.motion->wander();
      to(Grab::Return);
      break;
    case Grab::Return:
      if (b.motion->wandering()) {
        b.grab = Grab::Idle;
        b.next_grab_us = now + (b.last_thrown ? 2'000'000 + (b.index % 5) * 400'000 : 300'000);
      }
      break;
  }
}

void raise_fd_limit(std::size_t wanted) {
  rlimit r{};
  if (getrlimit(RLIMIT_NOFILE, &r) != 0) return;
  if (r.rlim_cur >= wanted) return;
  r.rlim_cur = std::min<rlim_t>(r.rlim_max, wanted);
  setrlimit(RLIMIT_NOFILE, &r);
}

struct Summary {
  int joined = 0, dropped = 0, failed = 0, join_retries = 0;
  std::uint64_t reconnects = 0;
  std::uint64_t errors = 0, corrections = 0, commands = 0, rejected = 0;
  double snap_mean = 0, snap_min = 0, snap_max = 0;
  double down_mean = 0, down_max = 0, up_mean = 0, up_max = 0;
  vw::client::AgeHistogram ages;
  GrabCounts grabs;
  std::map<std::string, std::uint64_t> refusals, correction_reasons;
};

nlohmann::ordered_json grab_json(const GrabCounts& g) {
  return {{"attempts", g.attempts},
          {"aborted", g.aborted},
          {"aborted_moved", g.moved},
          {"aborted_slow", g.slow},
          {"aborted_unseen", g.unseen},
          {"sent", g.sent},
          {"accepted", g.accepted},
          {"refused", g.refused},
          {"carried", g.carried},
          {"throws", g.throws},
          {"throws_refused", g.throws_refused}};
}

double active_seconds(const Bot& b) {
  if (!b.joined) return 0;
  return std::max(1e-3, seconds(b.ended_us - b.joined_us));
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"vwbots: many scripted clients in one process, for load tests"};
  Args a;
  app.add_option("--server", a.server, "Server HOST:PORT (default 127.0.0.1:7777)");
  app.add_option("--bots", a.bots, "Number of bots (1..2000)")->required();
  app.add_option("--duration", a.duration, "Seconds the run lasts, ramp included")->required();
  app.add_option("--rate", a.rate, "Input rate per bot in Hz (1..120, default 60)");
  app.add_option("--ramp", a.ramp,
                 "Seconds over which bots join (default bots/100, <= duration/2)");
  app.add_option("--threads", a.threads, "I/O threads, one context each (1 or 2, default 1)");
  app.add_option("--report", a.report, "Write the JSON report to this file");
  app.add_flag("--tcp-only", a.tcp_only, "Snapshots and inputs over TCP");
  app.add_flag("--still", a.still,
               "Bots stand still at their spawn and grab nothing: with a world at rest, what a "
               "still world costs (kbps_down)");
  app.add_option("--max-p99-ms", a.max_p99_ms, "Fail when the pose age p99 exceeds this (ms)");
  app.add_option("--max-kbps", a.max_kbps, "Fail when a bot's downstream exceeds this (kbit/s)");
  app.add_option("--max-drops", a.max_drops,
                 "Fail when more bots than this dropped or failed to join (default 0)");
  app.add_option("--directory", a.directory,
                 "Region servers' HTTP HOST:PORT,...: a bot whose server dies asks GET /directory "
                 "where its region is served now and joins there (for 30 s)");
  app.add_option("--auth-key", a.auth_key,
                 "Key file of a closed server (vwserver --auth-key): each bot mints its own "
                 "connect token for --server with it")
      ->check(CLI::ExistingFile);
  app.add_option("--min-grabs", a.min_grabs,
                 "Fail when the bots made fewer accepted grabs than this, in all (a grab is "
                 "accepted when the server did not refuse it by the throw, a second later)");
  app.add_option("--min-snapshot-rate", a.min_snapshot_rate,
                 "Fail when a joined bot completed fewer snapshot ticks per second");
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e) == 0 ? 0 : 2;
  }
  auto bad = [](const std::string& m) {
    std::cerr << "vwbots: " << m << "\n";
    return 2;
  };
  auto addr = vw::client::ServerAddress::parse(a.server);
  if (!addr) return bad(addr.error().message);
  if (a.bots < 1 || a.bots > 2000) return bad("--bots must be in 1..2000");
  if (!(a.duration > 0 && a.duration <= 86400)) return bad("--duration must be in (0, 86400] s");
  if (!(a.rate >= 1 && a.rate <= 120)) return bad("--rate must be in [1, 120] Hz");
  if (a.threads < 1 || a.threads > 2) return bad("--threads must be 1 or 2");
  if (a.ramp < 0) a.ramp = std::min(a.duration / 2, a.bots / 100.0);
  if (!(a.ramp >= 0 && a.ramp < a.duration)) return bad("--ramp must be in [0, duration)");
  if (a.max_drops < 0) return bad("--max-drops must be >= 0");
  std::optional<vw::net::AuthKey> auth_key;
  if (!a.auth_key.empty()) {
    auto k = vw::net::AuthKey::load(a.auth_key);
    if (!k) return bad(k.error().message);
    auth_key = *k;
  }
  if (a.min_grabs && *a.min_grabs < 0) return bad("--min-grabs must be >= 0");
  std::vector<vw::client::ServerAddress> directory;
  if (!a.directory.empty()) {
    auto d = vw::client::ServerAddress::parse_list(a.directory, "--directory");
    if (!d) return bad(d.error().message);
    directory = *d;
  }

  raise_fd_limit(static_cast<std::size_t>(a.bots) * 2 + 64);

  auto cache = std::make_shared<vw::client::MeshCache>();
  std::vector<std::unique_ptr<IoContext>> ios;
  for (int i = 0; i < a.threads; ++i) ios.push_back(std::make_unique<IoContext>());
  std::vector<Bot> bots(static_cast<std::size_t>(a.bots));
  const std::int64_t t0 = Connection::now_us();
  const std::int64_t end = t0 + static_cast<std::int64_t>(a.duration * 1e6);
  for (int i = 0; i < a.bots; ++i) {
    Bot& b = bots[static_cast<std::size_t>(i)];
    b.index = i;
    b.rng = static_cast<std::uint64_t>(i) * 0x9e3779b97f4a7c15ull + 1;
    b.start_at_us = t0 + static_cast<std::int64_t>(a.ramp * 1e6 * i / a.bots);
  }

  // One loop per thread over its bots (i % threads): start those due, run I/O, note joins and
  // ends. Bounded by the run's end.
  auto run_thread = [&](int th) {
    IoContext& io = *ios[static_cast<std::size_t>(th)];
    for (;;) {
      const std::int64_t now = Connection::now_us();
      if (now >= end) break;
      for (int i = th; i < a.bots; i += a.threads) {
        Bot& b = bots[static_cast<std::size_t>(i)];
        if (!b.started && now >= b.start_at_us) {
          b.started = true;
          if (b.join_retries == 0) b.connect_started_us = now;
          vw::client::ClientOptions o;
          o.name = "bot-" + std::to_string(i);
          o.tcp_only = a.tcp_only;
          o.input_rate_hz = a.rate;
          o.interpolate = false;  // bots do not render: no jitter buffer (memory)
          o.history_ticks = 32;
          o.handshake_timeout_us = 10'000'000;
          // Each attempt is a new connection: the library's retry policy (join_retries,
          // join_retry_us, doubling) goes on from the attempts made so far.
          o.join_retries = std::max(0, o.join_retries - b.join_retries);
          o.join_retry_us <<= b.join_retries;
          if (auth_key) {
            auto token = vw::net::mint_token(*auth_key, o.name, a.server, wall_seconds(), 600);
            if (token) o.auth_token = vw::net::encode_token(*token);
          }
          b.conn = std::make_unique<Connection>(io, *addr, o, cache);
          if (!directory.empty()) b.conn->set_directory(directory);
          // A reconnection through the directory is a new session with no pose source: the bot
          // starts again from the new server's spawn (a Redirect keeps the source going).
          b.conn->set_on_tick([&b, still = a.still](Connection& c, std::int64_t t) {
            if (still) {
              if (!b.motion_still || c.session().pose_source() != b.motion_still) {
                b.motion_still = std::make_shared<vw::client::FixedMotion>(
                    vw::client::spawn_avatar(c.session().spawn()));
                c.session().set_pose_source(b.motion_still);
              }
              note_events(b, c.session());
              return;
            }
            if (!b.motion || c.session().pose_source() != b.motion) {
              b.motion = std::make_shared<BotMotion>(
                  c.session().spawn(), static_cast<std::uint64_t>(b.index) * 7919 + 1);
              c.session().set_pose_source(b.motion);
            }
            bot_tick(b, c, t);
          });
          b.conn->start();
        }
        if (!b.conn || b.ended_us) continue;
        auto& s = b.conn->session();
        if (!b.joined && s.streaming()) {
          b.joined = true;
          b.joined_us = now;
        }
        if (s.closed() && !b.joined && s.join_retry_at()) {
          // Refused with "retry shortly": join again when the session says (as a person would).
          b.start_at_us = *s.join_retry_at();
          b.refused.push_back(std::move(b.conn));
          b.started = false;
          ++b.join_retries;
          continue;
        }
        // With a directory a lost server is not the end while the bot looks its region up.
        if (directory.empty() ? s.closed() : b.conn->closed() && !b.conn->finding_region()) {
          b.reconnects = b.conn->directory_reconnects();
          b.ended_us = now;
          b.error = s.close_reason();
          (b.joined ? b.dropped : b.failed) = true;
          b.stats = s.stats();
        }
      }
      io.run_for(std::chrono::milliseconds(10));
    }
  };
  std::vector<std::thread> workers;
  for (int th = 1; th < a.threads; ++th) workers.emplace_back(run_thread, th);
  run_thread(0);
  for (auto& w : workers) w.join();

  // The end: every live bot says Bye; the contexts run until the Byes are out (bounded).
  const std::int64_t stop = Connection::now_us();
  for (auto& b : bots) {
    if (!b.conn && !b.ended_us && b.join_retries > 0) {
      b.ended_us = stop;
      b.failed = true;
      b.error = "refused " + std::to_string(b.join_retries) +
                " times (\"retry shortly\"), waiting to retry at the end";
      continue;
    }
    if (!b.conn || b.ended_us) continue;
    auto& s = b.conn->session();
    b.reconnects = b.conn->directory_reconnects();
    if (!b.joined && s.streaming()) {
      b.joined = true;
      b.joined_us = stop;
    }
    b.ended_us = stop;
    if (!b.joined) {
      b.failed = true;
      b.error = s.closed() ? s.close_reason()
                           : std::string("not streaming by the end (") +
                                 vw::client::state_name(s.state()) + ")";
    }
    b.stats = s.stats();
    note_events(b, s);
    b.conn->close("load test over");
  }
  for (int round = 0; round < 100; ++round) {
    bool open = false;
    for (auto& io : ios) io->run_for(5ms);
    for (auto& b : bots) open = open || (b.conn && !b.conn->closed());
    if (!open) break;
  }
  bots.front().conn.reset();  // (the rest are released below, after the report)

  // ---- figures ----
  Summary sm;
  sm.snap_min = 1e300;
  nlohmann::ordered_json per_bot = nlohmann::json::array();
  for (const auto& b : bots) {
    const double secs = active_seconds(b);
    const double snaps = b.joined ? static_cast<double>(b.stats.ticks_completed) / secs : 0;
    const double down = b.joined ? static_cast<double>(b.stats.bytes_down) * 8 / 1000 / secs : 0;
    const double up = b.joined ? static_cast<double>(b.stats.bytes_up) * 8 / 1000 / secs : 0;
    if (b.joined) {
      ++sm.joined;
      sm.snap_mean += snaps;
      sm.snap_min = std::min(sm.snap_min, snaps);
      sm.snap_max = std::max(sm.snap_max, snaps);
      sm.down_mean += down;
      sm.down_max = std::max(sm.down_max, down);
      sm.up_mean += up;
      sm.up_max = std::max(sm.up_max, up);
    }
    sm.dropped += b.dropped;
    sm.failed += b.failed;
    sm.join_retries += b.join_retries;
    sm.reconnects += b.reconnects;
    sm.errors += b.stats.errors;
    sm.corrections += b.stats.corrections;
    sm.commands += b.stats.commands_sent;
    sm.rejected += b.commands_rejected;
    sm.ages.merge(b.stats.pose_age);
    sm.grabs.add(b.counts);
    for (const auto& [k, n] : b.refusals) sm.refusals[k] += n;
    for (const auto& [k, n] : b.correction_reasons) sm.correction_reasons[k] += n;
    per_bot.push_back(
        {{"index", b.index},
         {"name", "bot-" + std::to_string(b.index)},
         {"joined", b.joined},
         {"dropped", b.dropped},
         {"failed", b.failed},
         {"error", b.error},
         {"join_ms", b.joined ? seconds(b.joined_us - b.connect_started_us) * 1e3 : 0},
         {"snapshots_per_s", snaps},
         {"snapshot_parts", b.stats.snapshot_parts},
         {"pose_age_ms",
          {{"p50", b.stats.pose_age.percentile(50)},
           {"p95", b.stats.pose_age.percentile(95)},
           {"p99", b.stats.pose_age.percentile(99)}}},
         {"kbps_down", down},
         {"kbps_up", up},
         {"corrections", b.stats.corrections},
         {"errors", b.stats.errors},
         {"commands_sent", b.stats.commands_sent},
         {"commands_rejected", b.commands_rejected},
         {"grabs", grab_json(b.counts)}});
  }
  if (sm.joined > 0) {
    sm.snap_mean /= sm.joined;
    sm.down_mean /= sm.joined;
    sm.up_mean /= sm.joined;
  } else {
    sm.snap_min = 0;
  }

  std::vector<std::string> violations;
  if (a.min_grabs && sm.grabs.accepted < static_cast<std::uint64_t>(*a.min_grabs)) {
    violations.push_back("--min-grabs " + std::to_string(*a.min_grabs) + ": " +
                         std::to_string(sm.grabs.accepted) + " grabs accepted (" +
                         std::to_string(sm.grabs.sent) + " sent)");
  }
  if (a.max_p99_ms && sm.ages.percentile(99) > *a.max_p99_ms) {
    violations.push_back("--max-p99-ms " + std::to_string(*a.max_p99_ms) + ": pose age p99 was " +
                         std::to_string(sm.ages.percentile(99)) + " ms");
  }
  if (a.max_kbps && sm.down_max > *a.max_kbps) {
    violations.push_back("--max-kbps " + std::to_string(*a.max_kbps) +
                         ": the busiest bot received " + std::to_string(sm.down_max) + " kbit/s");
  }
  if (sm.dropped + sm.failed > a.max_drops) {
    violations.push_back("--max-drops " + std::to_string(a.max_drops) + ": " +
                         std::to_string(sm.dropped) + " dropped and " + std::to_string(sm.failed) +
                         " failed to join");
  }
  if (a.min_snapshot_rate && (sm.joined == 0 || sm.snap_min < *a.min_snapshot_rate)) {
    violations.push_back("--min-snapshot-rate " + std::to_string(*a.min_snapshot_rate) +
                         ": the slowest bot completed " + std::to_string(sm.snap_min) +
                         " snapshots/s");
  }

  nlohmann::ordered_json report;
  report["server"] = addr->str();
  report["bots"] = a.bots;
  report["duration_s"] = a.duration;
  report["rate_hz"] = a.rate;
  report["ramp_s"] = a.ramp;
  report["threads"] = a.threads;
  report["tcp_only"] = a.tcp_only;
  report["still"] = a.still;
  report["joined"] = sm.joined;
  report["dropped"] = sm.dropped;
  report["failed"] = sm.failed;
  report["join_retries"] = sm.join_retries;
  report["directory_reconnects"] = sm.reconnects;
  report["errors"] = sm.errors;
  report["corrections"] = sm.corrections;
  report["commands_sent"] = sm.commands;
  report["commands_rejected"] = sm.rejected;
  report["grabs"] = grab_json(sm.grabs);
  report["refusals"] = sm.refusals;
  report["correction_reasons"] = sm.correction_reasons;
  report["snapshots_per_s"] = {{"mean", sm.snap_mean}, {"min", sm.snap_min}, {"max", sm.snap_max}};
  report["pose_age_ms"] = {{"p50", sm.ages.percentile(50)},
                           {"p95", sm.ages.percentile(95)},
                           {"p99", sm.ages.percentile(99)},
                           {"max", sm.ages.max_ms()},
                           {"samples", sm.ages.count()}};
  report["kbps_down"] = {{"mean", sm.down_mean}, {"max", sm.down_max}};
  report["kbps_up"] = {{"mean", sm.up_mean}, {"max", sm.up_max}};
  report["violations"] = violations;
  report["passed"] = violations.empty();
  report["per_bot"] = per_bot;

  std::printf("vwbots: %d bots against %s for %.1f s (ramp %.1f s, %.0f Hz inputs, %s)\n", a.bots,
              addr->str().c_str(), a.duration, a.ramp, a.rate, a.tcp_only ? "TCP only" : "UDP");
  std::printf("  %-22s %s\n", "metric", "value");
  std::printf("  %-22s %d / %d\n", "joined", sm.joined, a.bots);
  std::printf("  %-22s %d\n", "dropped", sm.dropped);
  std::printf("  %-22s %d\n", "failed to join", sm.failed);
  std::printf("  %-22s %d\n", "join retries", sm.join_retries);
  if (!directory.empty()) {
    std::printf("  %-22s %llu\n", "directory reconnects",
                static_cast<unsigned long long>(sm.reconnects));
  }
  std::printf("  %-22s mean %.1f  min %.1f  max %.1f\n", "snapshots/s", sm.snap_mean, sm.snap_min,
              sm.snap_max);
  std::printf("  %-22s p50 %.2f  p95 %.2f  p99 %.2f  max %.2f  (%llu samples)\n", "pose age ms",
              sm.ages.percentile(50), sm.ages.percentile(95), sm.ages.percentile(99),
              sm.ages.max_ms(), static_cast<unsigned long long>(sm.ages.count()));
  std::printf("  %-22s mean %.1f  max %.1f\n", "kbit/s down per bot", sm.down_mean, sm.down_max);
  std::printf("  %-22s mean %.1f  max %.1f\n", "kbit/s up per bot", sm.up_mean, sm.up_max);
  std::printf("  %-22s %llu\n", "corrections", static_cast<unsigned long long>(sm.corrections));
  std::printf("  %-22s %llu\n", "server errors", static_cast<unsigned long long>(sm.errors));
  std::printf("  %-22s %llu sent, %llu refused\n", "commands",
              static_cast<unsigned long long>(sm.commands),
              static_cast<unsigned long long>(sm.rejected));
  const GrabCounts& g = sm.grabs;
  std::printf("  %-22s %llu sent, %llu accepted (%llu seen carried), %llu refused\n", "grabs",
              static_cast<unsigned long long>(g.sent), static_cast<unsigned long long>(g.accepted),
              static_cast<unsigned long long>(g.carried),
              static_cast<unsigned long long>(g.refused));
  std::printf("  %-22s %llu (%llu refused)\n", "throws", static_cast<unsigned long long>(g.throws),
              static_cast<unsigned long long>(g.throws_refused));
  std::printf("  %-22s %llu, %llu given up (%llu body moved, %llu too slow, %llu not in sight)\n",
              "walks to a body", static_cast<unsigned long long>(g.attempts),
              static_cast<unsigned long long>(g.aborted), static_cast<unsigned long long>(g.moved),
              static_cast<unsigned long long>(g.slow), static_cast<unsigned long long>(g.unseen));
  if (sm.joined > 0) {
    auto per = [&](std::uint64_t n) { return static_cast<double>(n) / sm.joined; };
    std::uint64_t lo = ~0ull, hi = 0;
    for (const auto& b : bots) {
      if (!b.joined) continue;
      lo = std::min(lo, b.counts.accepted);
      hi = std::max(hi, b.counts.accepted);
    }
    std::printf("  %-22s sent %.2f  accepted %.2f (min %llu, max %llu)  throws %.2f\n",
                "grabs per bot", per(g.sent), per(g.accepted), static_cast<unsigned long long>(lo),
                static_cast<unsigned long long>(hi), per(g.throws));
  }
  for (const auto& [k, n] : sm.refusals) {
    std::printf("  %-22s %llu x %s\n", "refused", static_cast<unsigned long long>(n), k.c_str());
  }
  for (const auto& [k, n] : sm.correction_reasons) {
    std::printf("  %-22s %llu x %s\n", "corrected", static_cast<unsigned long long>(n), k.c_str());
  }
  int shown = 0;
  for (const auto& b : bots) {
    if ((b.dropped || b.failed) && shown++ < 5) {
      std::printf("  bot-%d %s: %s\n", b.index, b.dropped ? "dropped" : "failed", b.error.c_str());
    }
  }
  if (!a.report.empty()) {
    std::ofstream out(a.report);
    out << report.dump(2) << "\n";
    if (!out) {
      std::cerr << "vwbots: --report " << a.report << ": cannot write the file\n";
      return 1;
    }
  }
  for (const auto& v : violations) std::printf("vwbots: threshold broken: %s\n", v.c_str());
  bots.clear();
  for (auto& io : ios) io->poll();
  return violations.empty() ? 0 : 1;
}
