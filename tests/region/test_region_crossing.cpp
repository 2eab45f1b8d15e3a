// An avatar walking across a region border, end to end: two real vwserver processes (west and
// east of x = 0) over a real nats-server, and the C++ client library (vw::client::Connection)
// walking a head from west to east at 1.5 m/s. West asks east for a one-time ticket over the bus
// and sends the client Redirect; the library connects to east by itself and switches once east
// streams. Measured on the client, polled every 5 ms: the largest gap between the complete
// snapshot ticks the shown session received, and the largest step of its own avatar's shown
// (interpolated) pose between two polls.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <memory>

#include <gtest/gtest.h>

#include "region/region_processes.hpp"
#include "vw/client/connection.hpp"
#include "vw/net/token.hpp"

namespace {

using vw::Pose;
using vw::Quat;
using vw::Vec3;
using vw::client::Connection;

constexpr float kSpeed = 1.5f;  // m/s along +x, a brisk walk
constexpr float kStartX = -2.0f, kEyeHeight = 1.6f;

// Walks the head along +x from kStartX, the hands where they are at spawn.
struct Walk final : vw::client::PoseSource {
  vw::client::AvatarPose sample(double t) override {
    const Pose head{Quat::identity(),
                    Vec3(kStartX + kSpeed * static_cast<float>(t), kEyeHeight, 0.0f)};
    return vw::client::spawn_avatar(head);
  }
};

// A 14 m by 4 m floor split at x = 0, walls at both ends, one spawn point in the west; the
// region map's path.
std::string write_walk_map(const std::filesystem::path& dir) {
  std::ofstream(dir / "walk.json") << R"({"version": 1, "name": "walk",
    "meshes": {"slab": {"primitive": "box", "half_extents": [7, 0.25, 2]},
               "wall": {"primitive": "box", "half_extents": [0.1, 1.5, 2]},
               "crate": {"primitive": "box", "half_extents": [0.25, 0.25, 0.25]}},
    "models": [
      {"name": "floor", "mesh": "slab", "kind": "stationary", "pose": {"p": [0, -0.25, 0]}},
      {"name": "wall_w", "mesh": "wall", "kind": "stationary", "pose": {"p": [-6.5, 1.5, 0]}},
      {"name": "wall_e", "mesh": "wall", "kind": "stationary", "pose": {"p": [6.5, 1.5, 0]}},
      {"name": "crate_w", "mesh": "crate", "kind": "dynamic", "pose": {"p": [-3, 0.25, 1.5]}},
      {"name": "crate_e", "mesh": "crate", "kind": "dynamic", "pose": {"p": [3, 0.25, 1.5]}}],
    "spawns": [{"name": "west", "pose": {"p": [-2, 1.6, 0]}}]})";
  const std::string map = (dir / "walk-regions.json").string();
  std::ofstream(map) << R"({"world": "walk.json")" << vwtest::kSplitAtZero;
  return map;
}

struct WalkResult {
  double max_gap_ms = 0;     // between complete ticks received by the shown session
  double max_gap_at_s = 0;   // walk time at the end of that gap
  double switch_gap_ms = 0;  // from the old server's last shown tick to the new one's first
  double max_step_m = 0;     // of the shown own-avatar head between two polls, after settling
  double max_step_at_s = 0;  // walk time of the largest step
  double switch_step_m = 0;  // the largest step within 0.25 s of the switch
  double switched_at_s = 0;  // walk time when the shown session changed server
  std::uint16_t final_port = 0;
  std::uint64_t redirects = 0;
  std::string failure;
};

// Connects to `port`, walks for `seconds`, polling every 5 ms.
WalkResult walk_across(int port, const std::string& token, double seconds) {
  WalkResult out;
  vw::client::ClientOptions o;
  o.name = "walker";
  o.auth_token = token;
  auto c = Connection::connect({"127.0.0.1", static_cast<std::uint16_t>(port)}, o);
  if (!c) {
    out.failure = c.error().message;
    return out;
  }
  Connection& conn = **c;
  conn.session().set_pose_source(std::make_shared<Walk>());
  const std::int64_t t0 = Connection::now_us();
  const vw::client::ClientSession* shown = &conn.session();
  std::uint32_t tick = 0;  // the shown session's newest complete tick (0: none yet)
  std::int64_t last_tick_at = t0;
  std::optional<Vec3> last_head;
  while (Connection::now_us() - t0 < static_cast<std::int64_t>(seconds * 1e6)) {
    conn.poll(std::chrono::milliseconds(5));
    const std::int64_t now = Connection::now_us();
    vw::client::ClientSession& s = conn.session();
    if (s.closed()) {
      out.failure = "the shown session closed: " + s.close_reason();
      break;
    }
    const double walked = static_cast<double>(now - t0) * 1e-6;
    if (&s != shown) {
      shown = &s;
      out.switched_at_s = walked;
      out.switch_gap_ms = static_cast<double>(now - last_tick_at) * 1e-3;
      tick = 0;  // the new server's ticks count from its own start
    }
    if (s.latest_tick() && *s.latest_tick() != tick) {
      tick = *s.latest_tick();
      const double gap = static_cast<double>(now - last_tick_at) * 1e-3;
      if (gap > out.max_gap_ms) {
        out.max_gap_ms = gap;
        out.max_gap_at_s = walked;
      }
      last_tick_at = now;
    }
    if (auto head = s.pose_at(s.avatar_ids()[0], now)) {
      const double step = last_head ? double(glm::length(head->p - *last_head)) : 0.0;
      // A fresh session's clock offset settles over its first Pongs (2 a second): from 0.6 s.
      if (walked > 0.6 && step > out.max_step_m) {
        out.max_step_m = step;
        out.max_step_at_s = walked;
      }
      if (out.switched_at_s > 0 && walked - out.switched_at_s < 0.25) {
        out.switch_step_m = std::max(out.switch_step_m, step);
      }
      last_head = head->p;
    }
  }
  out.max_gap_ms =
      std::max(out.max_gap_ms, static_cast<double>(Connection::now_us() - last_tick_at) * 1e-3);
  out.final_port = conn.server().port;
  out.redirects = conn.redirects_followed();
  if (out.failure.empty()) out.failure = conn.redirect_failure();
  conn.close("walk done");
  return out;
}

void expect_crossed(const WalkResult& r, const vwtest::TwoRegions& two) {
  EXPECT_GE(vwtest::sample(vwtest::metrics(two.http[0]), "vw_region_avatars_redirected_total"),
            1.0);
  EXPECT_GE(vwtest::sample(vwtest::metrics(two.http[1]), "vw_region_avatar_tickets_total"), 1.0);
  EXPECT_EQ(vwtest::sample(vwtest::metrics(two.http[0]), "vw_region_crossings_refused_total"), 0.0);
  EXPECT_EQ(r.failure, "");
  EXPECT_EQ(r.redirects, 1u);
  EXPECT_EQ(r.final_port, two.tcp[1]) << "the walk ended on east";
  // The head crosses x = 0.25 (the crossing depth) 1.5 s into the walk.
  EXPECT_GT(r.switched_at_s, 1.2);
  EXPECT_LE(r.switch_gap_ms, 100.0) << "the gap across the switch";
  // Elsewhere a gap is the loaded machine's (one server, nothing crossing): bounded loosely.
  EXPECT_LE(r.max_gap_ms, 250.0);
  // 5 ms of walking is 7.5 mm; 10 cm would be a jump.
  EXPECT_LT(r.switch_step_m, 0.1) << "at the switch";
  // Elsewhere the shown head may catch up after such a gap (a stalled process shows nothing,
  // then the walk so far: 1.5 m/s of it), but never more than that: no teleport.
  EXPECT_LT(r.max_step_m, 0.1 + 1.5 * r.max_gap_ms * 1e-3) << "at " << r.max_step_at_s << " s";
  std::printf(
      "walk across the border: switched at %.2f s; gap across the switch %.1f ms, largest "
      "gap %.1f ms (at %.2f s); largest step of the shown head between 5 ms polls %.1f mm "
      "at the switch, %.1f mm overall (at %.2f s)\n",
      r.switched_at_s, r.switch_gap_ms, r.max_gap_ms, r.max_gap_at_s, r.switch_step_m * 1e3,
      r.max_step_m * 1e3, r.max_step_at_s);
}

TEST(RegionCrossing, AWalkerIsRedirectedToTheNeighbourWithNoGapAndNoJumpOpenServers) {
  vwtest::NatsServer nats;
  VW_REQUIRE_NATS(nats);
  const auto dir = vwtest::region_temp_dir("vw-region-crossing-open-");
  const std::string map = write_walk_map(dir);
  vwtest::TwoRegions two;
  two.start(map, nats);
  const WalkResult r = walk_across(two.tcp[0], "", 3.0);
  expect_crossed(r, two);
  std::filesystem::remove_all(dir);
}

// Closed servers (--auth-key): the client starts with a token minted for west; east mints the
// handoff token, for its own address, with the same client id and user.
TEST(RegionCrossing, AWalkerIsRedirectedWithAHandoffTokenClosedServers) {
  vwtest::NatsServer nats;
  VW_REQUIRE_NATS(nats);
  const auto dir = vwtest::region_temp_dir("vw-region-crossing-closed-");
  const std::string map = write_walk_map(dir);
  const auto key = vw::net::AuthKey::random();
  const std::string key_file = (dir / "auth.key").string();
  ASSERT_TRUE(key.save_new(key_file));
  vwtest::TwoRegions two;
  two.start(map, nats, {"--auth-key", key_file});
  const auto now = static_cast<std::uint64_t>(std::time(nullptr));
  auto token =
      vw::net::mint_token(key, "walker", "127.0.0.1:" + std::to_string(two.tcp[0]), now, 60);
  ASSERT_TRUE(token);
  const WalkResult r = walk_across(two.tcp[0], vw::net::encode_token(*token), 3.0);
  expect_crossed(r, two);
  std::filesystem::remove_all(dir);
}

}  // namespace
