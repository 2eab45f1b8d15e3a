#include "vw/client/motion.hpp"

#include <algorithm>
#include <cmath>
#include <fstream>
#include <sstream>

#include <nlohmann/json.hpp>

#include "vw/geometry/quaternion.hpp"

namespace vw::client {

AvatarPose spawn_avatar(const Pose& head) {
  AvatarPose a;
  a.head = head;
  a.right = {head.q, head.apply({0.25f, -0.45f, -0.3f})};
  a.left = {head.q, head.apply({-0.25f, -0.45f, -0.3f})};
  return a;
}

namespace {

float unit_random(std::uint64_t& s) {  // splitmix64 -> [0, 1)
  s += 0x9e3779b97f4a7c15ull;
  std::uint64_t z = s;
  z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
  z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
  z ^= z >> 31;
  return static_cast<float>(z >> 40) / static_cast<float>(1ull << 24);
}

Quat yaw_pitch(float yaw, float pitch) {
  return from_unit_axis_angle({0, 1, 0}, yaw) * from_unit_axis_angle({1, 0, 0}, pitch);
}

}  // namespace

ScriptedMotion::ScriptedMotion(const Pose& spawn, std::uint64_t seed, float radius)
    : spawn_(spawn), radius_(radius) {
  std::uint64_t s = seed;
  speed_ = 0.3f + 0.4f * unit_random(s);  // rad/s around the circle: < 0.3 m/s
  phase_ = 2 * kPi * unit_random(s);
  yaw_amp_ = 0.3f + 0.5f * unit_random(s);
  pitch_amp_ = 0.1f + 0.2f * unit_random(s);
}

AvatarPose ScriptedMotion::sample(double t_seconds) {
  const float t = static_cast<float>(t_seconds);
  // Circle through the spawn: centre one radius to the spawn's right, angle 0 at the spawn.
  const Vec3 right = spawn_.apply_direction({1, 0, 0});
  const Vec3 fwd = spawn_.apply_direction({0, 0, -1});
  const Vec3 centre = spawn_.p + radius_ * right;
  const float a = speed_ * t;
  const Vec3 pos = centre - radius_ * std::cos(a) * right + radius_ * std::sin(a) * fwd;
  // Look around: yaw and pitch oscillate from 0 at t = 0.
  const float yaw = yaw_amp_ * std::sin(0.5f * t + phase_) - yaw_amp_ * std::sin(phase_);
  const float pitch = pitch_amp_ * std::sin(0.37f * t);
  AvatarPose out = spawn_avatar({normalize_fast(spawn_.q * yaw_pitch(yaw, pitch)), pos});
  // Hands reach forward and back (0 .. 0.25 m) out of phase.
  const Vec3 head_fwd = out.head.apply_direction({0, 0, -1});
  const float reach_r = 0.125f * (1 - std::cos(1.3f * t));
  const float reach_l = 0.125f * (1 - std::cos(1.1f * t + 0.5f)) - 0.125f * (1 - std::cos(0.5f));
  out.right.p += reach_r * head_fwd;
  out.left.p += reach_l * head_fwd;
  if (reach_blend_ > 0) {
    const float b = std::clamp(reach_blend_, 0.0f, 1.0f);
    out.right.p = out.right.p + b * (reach_target_ - out.right.p);
  }
  return out;
}

Result<std::shared_ptr<TraceMotion>> TraceMotion::load(const std::string& path) {
  std::ifstream in(path);
  if (!in) return fail("trace " + path + ": cannot open the file");
  std::stringstream ss;
  ss << in.rdbuf();
  return parse(ss.str(), path);
}

Result<std::shared_ptr<TraceMotion>> TraceMotion::parse(const std::string& text,
                                                        const std::string& what) {
  auto out = std::make_shared<TraceMotion>();
  std::istringstream in(text);
  std::string line;
  int n = 0;
  auto pose_of = [](const nlohmann::json& j, Pose& p) -> bool {
    if (!j.is_array() || j.size() != 7) return false;
    float v[7];
    for (std::size_t i = 0; i < 7; ++i) {
      if (!j[i].is_number()) return false;
      v[i] = j[i].get<float>();
      if (!std::isfinite(v[i])) return false;
    }
    auto q = normalize({v[0], v[1], v[2], v[3]});
    if (!q) return false;
    p = {*q, {v[4], v[5], v[6]}};
    return true;
  };
  while (std::getline(in, line)) {
    ++n;
    if (line.find_first_not_of(" \t\r") == std::string::npos) continue;
    const std::string where = what + " line " + std::to_string(n);
    nlohmann::json j = nlohmann::json::parse(line, nullptr, false);
    if (j.is_discarded() || !j.is_object()) return fail(where + ": not a JSON object");
    if (!j.contains("t") || !j["t"].is_number()) return fail(where + ": \"t\" must be a number");
    Sample s;
    s.t = j["t"].get<double>();
    if (!std::isfinite(s.t)) return fail(where + ": \"t\" must be finite");
    if (!out->samples_.empty() && !(s.t > out->samples_.back().t)) {
      return fail(where + ": \"t\" must increase");
    }
    Pose head;
    if (!j.contains("head") || !pose_of(j["head"], head)) {
      return fail(where + ": \"head\" must be [qw,qx,qy,qz,px,py,pz] with a non-zero quaternion");
    }
    s.pose = spawn_avatar(head);
    for (const char* hand : {"left", "right"}) {
      if (!j.contains(hand)) continue;
      Pose& p = std::string(hand) == "left" ? s.pose.left : s.pose.right;
      if (!pose_of(j[hand], p)) {
        return fail(where + ": \"" + hand + "\" must be [qw,qx,qy,qz,px,py,pz]");
      }
    }
    out->samples_.push_back(s);
  }
  if (out->samples_.empty()) return fail(what + ": no samples");
  return out;
}

AvatarPose TraceMotion::sample(double t_seconds) {
  const auto& s = samples_;
  if (s.size() == 1) return s[0].pose;
  const double t0 = s.front().t, span = s.back().t - t0;
  double t = t0 + std::fmod(std::max(0.0, t_seconds), span);
  auto it =
      std::upper_bound(s.begin(), s.end(), t, [](double v, const Sample& x) { return v < x.t; });
  if (it == s.begin()) return s.front().pose;
  if (it == s.end()) return s.back().pose;
  const Sample& b = *it;
  const Sample& a = *(it - 1);
  const float u = static_cast<float>((t - a.t) / (b.t - a.t));
  return {interpolate(a.pose.head, b.pose.head, u), interpolate(a.pose.left, b.pose.left, u),
          interpolate(a.pose.right, b.pose.right, u)};
}

}  // namespace vw::client
