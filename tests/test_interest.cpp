// Interest management: Snapshot.removed in the protocol, the per-client policy on a real World
// (budget, floor rate, priority, culling with hysteresis), and two real clients either side of a
// wall on a real server over loopback. Every wait is bounded.
#include <chrono>
#include <cmath>
#include <map>
#include <memory>
#include <optional>
#include <random>
#include <thread>
#include <vector>

#include <gtest/gtest.h>
#include <spdlog/spdlog.h>

#include "test_server_world.hpp"
#include "vw/client/connection.hpp"
#include "vw/geometry/primitives.hpp"
#include "vw/net/frames.hpp"
#include "vw/net/snapshot.hpp"
#include "vw/server/interest.hpp"
#include "vw/server/server.hpp"
#include "vw/world/world.hpp"

namespace {

using namespace vw;
using namespace std::chrono_literals;

// ---- Snapshot.removed -------------------------------------------------------------------------

std::vector<net::EntityPose> line_of_bodies(std::uint32_t n, float dx = 0) {
  std::vector<net::EntityPose> v;
  for (std::uint32_t e = 0; e < n; ++e) {
    v.push_back({e, Pose::translation({static_cast<float>(e) + dx, 1, 0})});
  }
  return v;
}

TEST(ProtocolSnapshot, RemovedEntitiesLeaveTheClientsState) {
  net::SnapshotSender sender;
  net::SnapshotReceiver receiver;
  auto parts = sender.encode(1, 1000, line_of_bodies(4), net::kMaxDatagramPayload);
  ASSERT_TRUE(parts);
  for (const auto& p : *parts) receiver.apply_envelope(p);
  ASSERT_EQ(receiver.latest_complete_tick(), 1u);
  sender.acknowledge(1);
  ASSERT_TRUE(receiver.pose(2));

  // Tick 2 removes entity 2 and moves entity 0.
  const std::vector<std::uint32_t> removed{2};
  const auto codes =
      net::quantise_all({}, std::vector<net::EntityPose>{{0, Pose::translation({0.5f, 1, 0})}});
  parts = sender.encode(2, 2000, codes, net::kMaxDatagramPayload, {}, removed);
  ASSERT_TRUE(parts) << parts.error().message;
  EXPECT_EQ(sender.last_stats().removed, 1u);
  EXPECT_FALSE(sender.state(2)->has(2));
  for (const auto& p : *parts) {
    EXPECT_NE(receiver.apply_envelope(p), net::PartStatus::Malformed) << receiver.last_error();
  }
  ASSERT_EQ(receiver.latest_complete_tick(), 2u);
  EXPECT_FALSE(receiver.pose(2));  // forgotten
  EXPECT_TRUE(receiver.pose(1));   // kept from the baseline
  EXPECT_NEAR(receiver.pose(0)->p.x, 0.5f, 1e-3f);
  ASSERT_NE(receiver.state(2), nullptr);
  EXPECT_EQ(receiver.state(2)->removed, removed);
  EXPECT_EQ(*receiver.state(2), *sender.state(2));

  // Sent again later: an absolute record, since the baseline no longer has it.
  sender.acknowledge(2);
  const auto back =
      net::quantise_all({}, std::vector<net::EntityPose>{{2, Pose::translation({7, 1, 0})}});
  parts = sender.encode(3, 3000, back, net::kMaxDatagramPayload);
  ASSERT_TRUE(parts);
  for (const auto& p : *parts) receiver.apply_envelope(p);
  ASSERT_TRUE(receiver.pose(2));
  EXPECT_NEAR(receiver.pose(2)->p.x, 7.0f, 1e-3f);
}

TEST(ProtocolSnapshot, RemovedListsAreChecked) {
  net::SnapshotSender sender;
  const auto codes = net::quantise_all({}, line_of_bodies(3));
  const std::vector<std::uint32_t> both{1};
  auto r = sender.encode(1, 0, codes, net::kMaxDatagramPayload, {}, both);
  ASSERT_FALSE(r);
  EXPECT_NE(r.error().message.find("both sent and removed"), std::string::npos);
  const std::vector<std::uint32_t> unordered{5, 4};
  r = sender.encode(1, 0, {}, net::kMaxDatagramPayload, {}, unordered);
  ASSERT_FALSE(r);
  EXPECT_NE(r.error().message.find("ascending"), std::string::npos);

  // A part other than 0 carrying a removed list is malformed on the receiver.
  const std::vector<std::uint32_t> rem{3};
  const auto bad = net::build_snapshot(
      {.tick = 5, .baseline_tick = 0, .part = 1, .part_count = 2, .body_count = 0, .removed = rem});
  net::SnapshotReceiver receiver;
  EXPECT_EQ(receiver.apply_envelope(bad), net::PartStatus::Malformed);
  EXPECT_NE(receiver.last_error().find("only allowed in part 0"), std::string::npos);
}

// ---- The policy, on a real World ---------------------------------------------------------------

// A floor and, when `wall`, a wall across x = 0 from z = -5 to z = 5, 4 m tall.
std::unique_ptr<World> walled_world(bool wall) {
  auto w = std::make_unique<World>();
  auto floor = w->add_mesh("floor", *primitives::box({40, 0.25f, 40}));
  EXPECT_TRUE(w->add_model({"floor",
                            *floor,
                            ModelKind::Stationary,
                            Pose::translation({0, -0.25f, 0}),
                            {},
                            Vec3(0),
                            Vec3(0)}));
  if (wall) {
    auto m = w->add_mesh("wall", *primitives::box({0.1f, 2, 5}));
    EXPECT_TRUE(w->add_model(
        {"wall", *m, ModelKind::Stationary, Pose::translation({0, 2, 0}), {}, Vec3(0), Vec3(0)}));
  }
  w->commit();
  return w;
}

// One client's stream driven by hand: bodies whose positions the test sets every tick, encoded
// with the client's sender, decoded by a receiver, acknowledged one tick later.
struct Stream {
  server::InterestConfig cfg;
  net::SnapshotSender sender;
  net::SnapshotReceiver receiver;
  server::ClientInterest interest;
  server::InterestSelection sel;
  server::InterestIndex index;
  std::vector<std::uint32_t> updates;  // per entity: ticks in which the client got a new pose
  std::vector<double> last_update, max_gap;
  std::size_t bytes = 0;
  std::uint32_t tick = 0;
  std::optional<std::uint32_t> pending_ack;
  // Entities count as changed only when their position did (as the server's moved list has it);
  // false: every entity changes every tick.
  bool track_changes = false;
  std::vector<Vec3> previous;

  explicit Stream(server::InterestConfig c) : cfg(c), interest(c, 1) {}

  void run(const World& world, const std::vector<Vec3>& positions, const Pose& eye, double now,
           const std::vector<server::InterestUnit>& units,
           const std::vector<std::uint32_t>& unit_of) {
    ++tick;
    if (pending_ack) sender.acknowledge(*pending_ack);
    pending_ack.reset();
    std::vector<net::EntityPose> poses;
    std::vector<server::InterestEntity> ents;
    for (std::uint32_t e = 0; e < positions.size(); ++e) {
      poses.push_back({e, Pose::translation(positions[e])});
      const bool changed = !track_changes || e >= previous.size() || previous[e] != positions[e];
      ents.push_back({e, positions[e], unit_of.empty() ? 0 : unit_of[e], changed});
    }
    previous = positions;
    const auto codes = net::quantise_all(sender.config().codec, poses);
    server::InterestTick t;
    t.tick = tick;
    t.now = now;
    t.dt = 1.0 / 60;
    t.entities = ents;
    t.codes = codes;
    t.units = units;
    t.max_entity = static_cast<std::uint32_t>(positions.size());
    index.build(t.entities, t.units, t.max_entity, cfg.cell_size, cfg.far_every);
    t.index = &index;
    interest.select(t, eye, sender, world, 16 * 1024, sel);
    if (sel.skip) return;
    net::SnapshotLimits limits;
    limits.max_bytes = sel.max_bytes;
    auto parts = sender.encode(tick, static_cast<std::uint64_t>(now * 1e6), sel.send,
                               net::kMaxDatagramPayload, limits, sel.removed);
    ASSERT_TRUE(parts) << parts.error().message;
    interest.sent(t, sender, 0);
    if (updates.size() < positions.size()) {
      updates.resize(positions.size(), 0);
      last_update.resize(positions.size(), now);
      max_gap.resize(positions.size(), 0);
    }
    for (const auto& p : *parts) {
      bytes += p.size();
      receiver.apply_envelope(p);
    }
    for (std::uint32_t e : sender.last_sent()) {
      ++updates[e];
      max_gap[e] = std::max(max_gap[e], now - last_update[e]);
      last_update[e] = now;
    }
    pending_ack = receiver.latest_complete_tick();
  }
};

TEST(Interest, LowBudgetStillRefreshesEveryBodyAtTheFloorRate) {
  auto world = walled_world(false);
  server::InterestConfig cfg;
  cfg.budget_kbps = 48;  // 100 bytes a tick at 60 Hz: a handful of records
  cfg.floor_hz = 1.0;
  Stream s(cfg);
  const std::vector<server::InterestUnit> units{{}};
  constexpr int kBodies = 120;
  std::vector<Vec3> pos(kBodies);
  const int ticks = 600;  // 10 s
  for (int k = 0; k < ticks; ++k) {
    const double now = k / 60.0;
    for (int e = 0; e < kBodies; ++e) {
      // Every body moves all the time, on a circle 2..14 m from the eye.
      const float r = 2.0f + 12.0f * static_cast<float>(e) / kBodies;
      const float a = static_cast<float>(now) * 0.5f + static_cast<float>(e);
      pos[e] = Vec3(r * std::cos(a), 1, r * std::sin(a));
    }
    s.run(*world, pos, Pose::translation({0, 1.7f, 0}), now, units, {});
  }
  // The budget holds: 48 kbit/s over 10 s, within one bucket of slack.
  const double kbps = static_cast<double>(s.bytes) * 8 / 1000 / 10.0;
  EXPECT_LT(kbps, 48 * 1.1) << kbps;
  RecordProperty("kbps", std::to_string(kbps));
  EXPECT_GT(kbps, 48 * 0.7) << kbps;  // and is used
  // Every body, near or far, got a fresh pose at least once a second (after the first second).
  for (int e = 0; e < kBodies; ++e) {
    EXPECT_GE(s.updates[e], 9u) << "body " << e;
    EXPECT_LE(s.max_gap[e], 1.0 / cfg.floor_hz + 0.1) << "body " << e;
  }
}

TEST(Interest, NearMovingBodyIsRefreshedMoreOftenThanAFarOne) {
  auto world = walled_world(false);
  server::InterestConfig cfg;
  cfg.budget_kbps = 32;
  cfg.floor_hz = 0.5;
  Stream s(cfg);
  const std::vector<server::InterestUnit> units{{}};
  // 0: near (1.5 m), 1: far (30 m), both moving the same; 2..41: mid-distance movers that
  // compete for the budget.
  std::vector<Vec3> pos(42);
  for (int k = 0; k < 600; ++k) {
    const double now = k / 60.0;
    const float a = static_cast<float>(now);
    pos[0] = Vec3(1.5f * std::cos(a), 1, 1.5f * std::sin(a));
    pos[1] = Vec3(30 + 1.5f * std::cos(a), 1, 1.5f * std::sin(a));
    for (int e = 2; e < 42; ++e) {
      pos[e] = Vec3(8 + 1.5f * std::cos(a + static_cast<float>(e)), 1,
                    static_cast<float>(e) + 1.5f * std::sin(a));
    }
    s.run(*world, pos, Pose::translation({0, 1.7f, 0}), now, units, {});
  }
  EXPECT_GT(s.updates[0], 2 * s.updates[1]) << s.updates[0] << " vs " << s.updates[1];
  RecordProperty("near_updates", static_cast<int>(s.updates[0]));
  RecordProperty("far_updates", static_cast<int>(s.updates[1]));
  EXPECT_GE(s.updates[1], 4u);  // the far one does not starve
}

// A crowd (issue 11: every avatar near every other): 1,200 bodies moving within 2 m of the
// client, far more than its budget carries in a tick. They are ranked a slice a tick, not all
// every tick, and still every one of them gets a fresh pose within the floor period.
TEST(Interest, ACrowdIsRankedASliceATickAndNoneStarves) {
  auto world = walled_world(false);
  server::InterestConfig cfg;  // 256 kbit/s, floor 1 Hz
  Stream s(cfg);
  const std::vector<server::InterestUnit> units{{}};
  constexpr int kBodies = 1200;
  std::vector<Vec3> pos(kBodies);
  std::size_t most_ranked = 0;
  for (int k = 0; k < 300; ++k) {  // 5 s
    const double now = k / 60.0;
    for (int e = 0; e < kBodies; ++e) {
      const float r = 0.3f + 1.7f * static_cast<float>(e) / kBodies;
      const float a = static_cast<float>(now) * 0.7f + static_cast<float>(e);
      pos[e] = Vec3(r * std::cos(a), 1, r * std::sin(a));
    }
    s.run(*world, pos, Pose::translation({0, 1.7f, 0}), now, units, {});
    if (k >= 60 && !s.sel.skip) most_ranked = std::max(most_ranked, s.sel.ranked);
  }
  // 256 kbit/s is ~530 bytes a tick, ~90 records: a slice is twice what fits, not the crowd.
  EXPECT_LT(most_ranked, std::size_t{kBodies} / 2) << "ranked in one tick";
  EXPECT_GT(most_ranked, 0u);
  RecordProperty("most_ranked", static_cast<int>(most_ranked));
  for (int e = 0; e < kBodies; ++e) {
    EXPECT_LE(s.max_gap[e], 1.0 / cfg.floor_hz + 0.25) << "body " << e;
  }
}

// The grid against the brute-force ranking it replaces (far_every = 1: every cell every tick),
// on random worlds: bodies near the client (its own and the neighbouring cells) are refreshed as
// often, within 15 % (+2 updates); far ones at least once per floor period plus far_every ticks;
// and the error the client sees, weighted as the priority weighs distance, within 4x (measured
// 2.9-3.3x: far bodies are refreshed at most 15 Hz, not as often as spare budget allows).
TEST(Interest, CellRankingMatchesTheBruteForceRanking) {
  auto world = walled_world(false);
  for (std::uint32_t seed : {1u, 2u, 3u}) {
    std::mt19937 rng(seed);
    std::uniform_real_distribution<float> u01(0.0f, 1.0f);
    constexpr int kBodies = 400;
    std::vector<Vec3> pos(kBodies), vel(kBodies);
    for (int e = 0; e < kBodies; ++e) {
      pos[e] = Vec3(u01(rng) * 36 - 18, 1, u01(rng) * 36 - 18);
      // A third of them still; the others drift at up to 0.5 m/s.
      vel[e] = e % 3 == 0 ? Vec3(0) : Vec3(u01(rng) - 0.5f, 0, u01(rng) - 0.5f);
    }
    const std::vector<Vec3> start = pos;
    server::InterestConfig brute_cfg;
    brute_cfg.far_every = 1;
    server::InterestConfig cell_cfg;  // the defaults: 2.5 m cells, far cells every 4 ticks
    Stream brute(brute_cfg), cells(cell_cfg);
    const std::vector<server::InterestUnit> units{{}};
    double brute_err = 0, cell_err = 0;
    const Pose eye = Pose::translation({0.3f, 1.7f, 0.4f});
    for (int k = 0; k < 480; ++k) {
      const double now = k / 60.0;
      for (int e = 0; e < kBodies; ++e) pos[e] += vel[e] / 60.0f;
      brute.run(*world, pos, eye, now, units, {});
      cells.run(*world, pos, eye, now, units, {});
      if (k < 60) continue;  // the first full snapshot is the same for both
      for (int e = 0; e < kBodies; ++e) {
        const float w = 1.0f / (1.0f + glm::length(pos[e] - eye.p) / brute_cfg.reference_distance);
        if (auto p = brute.receiver.pose(static_cast<std::uint32_t>(e))) {
          brute_err += w * glm::length(p->p - pos[e]);
        }
        if (auto p = cells.receiver.pose(static_cast<std::uint32_t>(e))) {
          cell_err += w * glm::length(p->p - pos[e]);
        }
      }
    }
    const float near = cell_cfg.cell_size;  // well inside the near cells
    const double slack = 1.0 / cell_cfg.floor_hz + 0.1 + cell_cfg.far_every / 60.0;
    for (int e = 0; e < kBodies; ++e) {
      if (vel[e] == Vec3(0)) continue;
      const double b = brute.updates[e], c = cells.updates[e];
      const auto flat = [&](const Vec3& p) { return glm::length(Vec3(p.x, eye.p.y, p.z) - eye.p); };
      if (flat(start[e]) < near && flat(pos[e]) < near) {
        EXPECT_GE(c, 0.85 * b - 2) << "seed " << seed << " near body " << e;
      }
      EXPECT_LE(cells.max_gap[e], slack) << "seed " << seed << " body " << e;
    }
    // Far cells are ranked every far_every ticks, so a far body is refreshed at most 60 /
    // far_every times a second where the brute force may spend spare budget on it every tick.
    EXPECT_LE(cell_err, 4.0 * brute_err) << "seed " << seed;
    RecordProperty("error_ratio_seed_" + std::to_string(seed),
                   std::to_string(cell_err / brute_err));
  }
}

// Bodies that stop while the client still lacks their last poses (a budget too small for them),
// and a client that then walks off: the cells it left are no longer walked and nothing there
// changes again, yet every body's last pose reaches it (handed to the far cells' queues; at 16
// kbit/s all 600 take 9 - 24 s; without the hand-over 586 never arrive).
TEST(Interest, BodiesLeftBehindUnsettledStillArrive) {
  auto world = walled_world(false);
  server::InterestConfig cfg;
  cfg.budget_kbps = 16;
  Stream s(cfg);
  s.track_changes = true;
  const std::vector<server::InterestUnit> units{{}};
  constexpr int kBodies = 600;
  std::vector<Vec3> pos(kBodies);
  for (int k = 0; k < 60 * 25; ++k) {
    const double now = k / 60.0;
    const double moving = std::min(now, 1.0);  // they stop after 1 s
    for (int e = 0; e < kBodies; ++e) {
      const float r = 0.2f + 1.8f * static_cast<float>(e) / kBodies;
      const float a = static_cast<float>(moving) + static_cast<float>(e);
      pos[e] = Vec3(r * std::cos(a), 1, r * std::sin(a));
    }
    // From 1.25 s on the client is 12 m away, its old cells far behind it.
    const Vec3 eye = now < 1.25 ? Vec3(0, 1.7f, 0) : Vec3(12, 1.7f, 0);
    s.run(*world, pos, Pose::translation(eye), now, units, {});
  }
  int stale = 0;
  for (int e = 0; e < kBodies; ++e) {
    const auto p = s.receiver.pose(static_cast<std::uint32_t>(e));
    if (!p || glm::length(p->p - pos[e]) > 0.02f) ++stale;
  }
  EXPECT_EQ(stale, 0) << "bodies whose last pose never reached the client";
  RecordProperty("stale", stale);
}

// A still world: after the first snapshot only keepalives go out, under 4 kbit/s with the
// datagram's header and tag and UDP/IPv4 headers counted, and never more than 0.5 s apart.
TEST(Interest, StillWorldCostsLessThanFourKilobitsPerSecond) {
  auto world = walled_world(false);
  server::InterestConfig cfg;
  Stream s(cfg);
  const std::vector<server::InterestUnit> units{{}};
  std::vector<Vec3> pos;
  for (int e = 0; e < 50; ++e) pos.emplace_back(static_cast<float>(e % 10), 1, e / 10);
  std::size_t bytes_before = 0, snapshots = 0;
  std::uint32_t last_ack = 0;
  double last_snapshot = 0, max_gap = 0;
  for (int k = 0; k < 60 * 12; ++k) {
    const double now = k / 60.0;
    if (k == 120) bytes_before = s.bytes;  // from 2 s on: the world has been sent
    s.run(*world, pos, Pose::translation({0, 1.7f, 0}), now, units, {});
    if (s.pending_ack && *s.pending_ack != last_ack) {
      last_ack = *s.pending_ack;
      if (k >= 120) {
        ++snapshots;
        max_gap = std::max(max_gap, now - last_snapshot);
      }
      last_snapshot = now;
    }
  }
  constexpr std::size_t kOverhead = net::kDatagramHeaderBytes + net::kDatagramTagBytes + 28;
  const double kbps =
      static_cast<double>(s.bytes - bytes_before + snapshots * kOverhead) * 8 / 1000 / 10.0;
  EXPECT_LE(kbps, 4.0) << kbps;
  EXPECT_GE(snapshots, 18u);  // 2 Hz over 10 s: acknowledgements keep flowing
  EXPECT_LE(max_gap, 0.5 + 1.5 / 60);
  RecordProperty("kbps", std::to_string(kbps));
}

TEST(Interest, CulledBehindAWallWithMarginAndHysteresis) {
  auto world = walled_world(true);
  server::InterestConfig cfg;
  cfg.cull_bodies = true;
  cfg.visibility_margin = 0.5f;
  cfg.hide_after = 0.5;
  Stream s(cfg);
  const Pose eye = Pose::translation({-3, 1.7f, 0});
  // One body east of the wall, moving north along x = 3 from z = 0 to z = 14 and back.
  std::vector<Vec3> pos(1);
  std::vector<server::InterestUnit> units{{}, {}};
  const std::vector<std::uint32_t> unit_of{1};
  std::optional<float> first_seen_z;
  std::optional<double> hidden_again_at;
  double back_behind_at = -1;
  for (int k = 0; k < 60 * 12; ++k) {
    const double now = k / 60.0;
    const float z = now < 6 ? static_cast<float>(now) * 2.5f - 1.0f
                            : 14.0f - static_cast<float>(now - 6) * 2.5f;
    pos[0] = Vec3(3, 1.2f, std::max(z, 0.0f));
    units[1] = {.center = pos[0], .radius = 0.3f, .owner = 0, .cullable = true, .key = 1};
    s.run(*world, pos, eye, now, units, unit_of);
    const bool have = s.receiver.pose(0).has_value();
    if (have && !first_seen_z) first_seen_z = pos[0].z;
    const bool plain = world->line_of_sight(eye.p, pos[0]);
    if (now < 6 && !first_seen_z) {
      EXPECT_FALSE(plain) << "in plain view at z " << pos[0].z << " but not sent";
    }
    if (now > 6 && !plain && back_behind_at < 0) back_behind_at = now;
    if (back_behind_at > 0 && !have && !hidden_again_at) hidden_again_at = now;
  }
  ASSERT_TRUE(first_seen_z);
  // Sent before the centre was in plain view (the margin), and never while fully hidden.
  const Vec3 at_first(3, 1.2f, *first_seen_z);
  EXPECT_FALSE(world->line_of_sight(eye.p, at_first)) << "first sent at z " << *first_seen_z;
  EXPECT_GT(*first_seen_z, 6.0f);  // not while deep behind the wall
  // Forgotten again once behind the wall, after the hysteresis, not at once.
  ASSERT_TRUE(hidden_again_at);
  EXPECT_GE(*hidden_again_at - back_behind_at, 0.3);
  EXPECT_LE(*hidden_again_at - back_behind_at, 2.0);
  EXPECT_TRUE(s.interest.culled(1));
}

// ---- Two clients either side of a wall, on a real server ---------------------------------------

scenes::SceneInfo wall_between(World& w) {
  auto floor = w.add_mesh("floor", *primitives::box({20, 0.25f, 20}));
  auto wall = w.add_mesh("wall", *primitives::box({0.1f, 2, 5}));
  EXPECT_TRUE(w.add_model({"floor",
                           *floor,
                           ModelKind::Stationary,
                           Pose::translation({0, -0.25f, 0}),
                           {},
                           Vec3(0),
                           Vec3(0)}));
  EXPECT_TRUE(w.add_model(
      {"wall", *wall, ModelKind::Stationary, Pose::translation({0, 2, 0}), {}, Vec3(0), Vec3(0)}));
  return {"wall-between",
          {{"west", Pose::translation({-3, 1.7f, 0})}, {"east", Pose::translation({3, 1.7f, 0})}}};
}

std::uint64_t other_head(const client::ClientSession& s) {
  for (const auto& [id, m] : s.models()) {
    if (m.name.ends_with("/head") && id != s.avatar_ids()[0]) return id;
  }
  return 0;
}

TEST(InterestServer, ClientsEitherSideOfAWallDoNotSeeEachOtherUntilRoundTheCorner) {
  spdlog::set_level(spdlog::level::warn);
  auto world = std::make_unique<World>();
  auto scene = wall_between(*world);
  auto probe = std::make_unique<World>();  // the same geometry, for the test's own sight lines
  wall_between(*probe);
  probe->commit();
  server::ServerConfig config;
  config.tcp_port = config.udp_port = 0;
  config.stats_interval = 0;
  config.log_level = "warn";
  auto server = server::Server::create(config, std::move(world), scene, {.handle_signals = false});
  ASSERT_TRUE(server) << server.error().message;
  (*server)->start();
  const client::ServerAddress addr{"127.0.0.1", (*server)->tcp_port()};
  auto a = client::Connection::connect(addr, {.name = "west"});
  ASSERT_TRUE(a) << a.error().message;
  auto b = client::Connection::connect(addr, {.name = "east"});
  ASSERT_TRUE(b) << b.error().message;
  auto& sa = (*a)->session();
  auto& sb = (*b)->session();
  const Pose west = sa.spawn(), east = sb.spawn();
  ASSERT_LT(west.p.x, 0);
  ASSERT_GT(east.p.x, 0);
  sa.set_head(west);
  sb.set_head(east);

  auto pump = [&](std::chrono::milliseconds d) {
    const auto until = std::chrono::steady_clock::now() + d;
    while (std::chrono::steady_clock::now() < until) {
      (*a)->poll(5ms);
      (*b)->poll(5ms);
    }
  };
  // Both stream for 1.5 s: neither is ever sent the other's avatar.
  const auto start = std::chrono::steady_clock::now();
  std::uint64_t b_in_a = 0, a_in_b = 0;
  while (std::chrono::steady_clock::now() - start < 1500ms) {
    pump(20ms);
    if (!b_in_a) b_in_a = other_head(sa);
    if (!a_in_b) a_in_b = other_head(sb);
    if (b_in_a) {
      EXPECT_FALSE(sa.received_pose(sa.models().at(b_in_a).entity));
    }
    if (a_in_b) {
      EXPECT_FALSE(sb.received_pose(sb.models().at(a_in_b).entity));
    }
  }
  ASSERT_NE(b_in_a, 0u) << "the west client never heard of the east client's avatar";
  ASSERT_NE(a_in_b, 0u);
  EXPECT_GE(sa.stats().ticks_completed, 2u);  // snapshots did flow (2 Hz when all is still)
  EXPECT_FALSE(sa.received_pose(sa.models().at(b_in_a).entity));
  EXPECT_FALSE(sb.received_pose(sb.models().at(a_in_b).entity));
  EXPECT_FALSE(sa.pose_at(b_in_a, client::Connection::now_us()));  // and is not drawn

  // East walks north round the end of the wall (z = 5) at 3 m/s, hands with the head, from
  // wherever the server last accepted it; west stands still.
  const std::uint32_t b_entity = sa.models().at(b_in_a).entity;
  std::optional<Vec3> first_received_at;
  auto walk_to = [&](float z_goal, std::chrono::seconds limit) {
    const auto t0 = std::chrono::steady_clock::now();
    auto last = t0;
    while (std::chrono::steady_clock::now() - t0 < limit) {
      const auto now = std::chrono::steady_clock::now();
      const float dt = std::chrono::duration<float>(now - last).count();
      last = now;
      Vec3 h = sb.avatar_pose().head.p;
      if (std::fabs(h.z - z_goal) < 1e-3f) break;
      h.z += std::clamp(z_goal - h.z, -3.0f * dt, 3.0f * dt);
      sb.set_head(Pose::translation(h));
      sb.set_hands(Pose::translation(h + Vec3(-0.2f, -0.4f, -0.2f)),
                   Pose::translation(h + Vec3(0.2f, -0.4f, -0.2f)));
      pump(10ms);
      if (!first_received_at && sa.received_pose(b_entity)) first_received_at = h;
    }
  };
  walk_to(12.0f, 10s);
  const Vec3 head = sb.avatar_pose().head.p;
  EXPECT_NEAR(head.z, 12.0f, 0.01f);
  pump(300ms);
  ASSERT_TRUE(first_received_at) << "the west client never received the east avatar";
  // Received before its head was in plain view from the west client's eye.
  EXPECT_FALSE(probe->line_of_sight(west.p, *first_received_at))
      << "first received with the head at z " << first_received_at->z;
  EXPECT_GT(first_received_at->z, 3.0f);
  EXPECT_TRUE(sa.pose_at(b_in_a, client::Connection::now_us()));
  const auto seen = sa.received_pose(b_entity);
  ASSERT_TRUE(seen);
  EXPECT_NEAR(seen->p.z, head.z, 0.5f);

  // Back behind the wall: hidden again (after the hysteresis), with an event.
  walk_to(0.0f, 10s);
  EXPECT_NEAR(sb.avatar_pose().head.p.z, 0.0f, 0.01f);
  pump(1500ms);
  EXPECT_FALSE(sa.received_pose(b_entity));
  EXPECT_FALSE(sa.pose_at(b_in_a, client::Connection::now_us()));
  bool hidden_event = false;
  for (const auto& e : sa.take_events()) {
    hidden_event =
        hidden_event || (e.kind == client::EventKind::ModelHidden && e.model_id == b_in_a);
  }
  EXPECT_TRUE(hidden_event);
  (*server)->stop();
}

}  // namespace

namespace {

// Exact poses (a debug codec) go through interest management too: a falling body is streamed.
TEST(InterestServer, ExactPoseClientsSeeBodiesMove) {
  auto server = vwtest::start_server();
  ASSERT_TRUE(server);
  client::ClientOptions o;
  o.exact_poses = true;
  o.interpolate = false;
  auto c = client::Connection::connect({"127.0.0.1", server->tcp_port()}, o);
  ASSERT_TRUE(c) << c.error().message;
  auto& s = (*c)->session();
  const auto deadline = std::chrono::steady_clock::now() + 5s;
  std::optional<float> first_y, last_y;
  while (std::chrono::steady_clock::now() < deadline && !(last_y && *last_y < 5.0f)) {
    (*c)->poll(10ms);
    if (auto id = s.find_model("ball")) {
      if (auto p = s.latest_pose(*id)) {
        if (!first_y) first_y = p->p.y;
        last_y = p->p.y;
      }
    }
  }
  ASSERT_TRUE(last_y);
  EXPECT_LT(*last_y, 5.0f) << "the ball (6 m up at start) never fell in the stream";
  server->stop();
}

}  // namespace
