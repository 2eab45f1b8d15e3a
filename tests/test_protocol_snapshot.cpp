// Snapshot deltas: through the network simulator (loss, duplication, jitter), the client's
// reconstruction equals the server's quantised poses for every complete tick; unchanged
// entities cost nothing; parts decode on their own; budgets; fuzzed input never crashes.
#include <cmath>
#include <cstdio>
#include <map>
#include <random>
#include <vector>

#include <gtest/gtest.h>

#include "netsim.hpp"
#include "vw/net/datagram.hpp"
#include "vw/net/frames.hpp"
#include "vw/net/snapshot.hpp"

namespace {

using namespace vw::net;
using Bytes = std::vector<std::uint8_t>;

constexpr std::uint64_t kTickUs = 16'667;

// A grid of still cubes with a few movers: `moving` entities on circles, one teleporting.
std::vector<EntityPose> scene(std::uint32_t count, std::uint32_t moving, std::uint32_t tick) {
  std::vector<EntityPose> out(count);
  for (std::uint32_t e = 0; e < count; ++e) {
    out[e].entity = e;
    out[e].pose.p = vw::Vec3{float(e % 30), 0.25f, float(e / 30)};
  }
  for (std::uint32_t e = 0; e < moving && e < count; ++e) {
    const float t = float(tick) / 60.0f + float(e);
    out[e].pose.p += vw::Vec3{std::cos(t) * 0.5f, 0.1f * std::sin(3 * t), std::sin(t) * 0.5f};
    out[e].pose.q = vw::from_unit_axis_angle({0, 1, 0}, t);
  }
  if (count > 50) out[50].pose.p.x += float((tick / 30) % 4) * 10.0f;  // a jump now and then
  return out;
}

TickState quantised_state(const PoseCodecConfig& cfg, const std::vector<EntityPose>& poses) {
  TickState s;
  for (const auto& ep : poses) s.set(ep.entity, quantise(cfg, ep.pose));
  return s;
}

// sealed: through seal/open and replay windows (which drop the link's duplicates); raw: the
// envelopes themselves, so the receiver meets duplicates too.
void run_lossy_link(bool sealed) {
  const PoseCodecConfig cfg = default_codec();
  SnapshotSender sender({.codec = cfg});
  SnapshotReceiver receiver({.codec = cfg});
  const SessionKey key = SessionKey::random();
  ReplayWindow client_window, server_window;
  vwtest::NetSim down({.latency_us = 40'000,
                       .jitter_us = 30'000,
                       .loss = 0.2,
                       .duplicate = 0.1,
                       .reorder = 0.05,
                       .reorder_delay_us = 50'000,
                       .seed = 1});
  vwtest::NetSim up(
      {.latency_us = 40'000, .jitter_us = 30'000, .loss = 0.2, .duplicate = 0.1, .seed = 2});
  std::uint64_t down_seq = 0, up_seq = 0;
  std::map<std::uint32_t, TickState> truth;  // the server's quantised world per tick
  std::size_t checked = 0, multi_part_ticks = 0, delta_ticks = 0;
  std::uint32_t acked_sent = 0;

  constexpr std::uint32_t kTicks = 400;
  for (std::uint32_t tick = 1; tick <= kTicks + 20; ++tick) {
    const std::uint64_t now = tick * kTickUs;
    if (tick <= kTicks) {
      // Big bursts now and then (many entities changing) force multi-part snapshots.
      const std::uint32_t moving = tick % 50 == 0 ? 600 : 25;
      const auto poses = scene(700, moving, tick);
      truth[tick] = quantised_state(cfg, poses);
      auto parts = sender.encode(tick, now, poses, kMaxDatagramPayload);
      ASSERT_TRUE(parts) << parts.error().message;
      if (parts->size() > 1) ++multi_part_ticks;
      if (sender.last_stats().baseline_tick != 0) ++delta_ticks;
      ASSERT_EQ(*sender.state(tick), truth[tick]);  // no budget: the client gets everything
      for (const auto& p : *parts) {
        if (!sealed) {
          down.send(p, now);
          continue;
        }
        auto d = seal(key, Direction::ServerToClient, 9, down_seq++, p);
        ASSERT_TRUE(d);
        down.send(std::move(*d), now);
      }
    }
    for (auto& d : down.receive(now)) {
      Bytes payload = d;
      if (sealed) {
        auto o = open(key, Direction::ServerToClient, d, &client_window);
        if (!o) {
          ASSERT_EQ(o.error().fault, DatagramFault::Replayed);  // the simulator's duplicates
          continue;
        }
        payload = std::move(o->payload);
      }
      auto env = open_message(payload);
      ASSERT_TRUE(env) << env.error().message;
      const auto status = receiver.apply(*(*env)->message_as_Snapshot());
      ASSERT_NE(status, PartStatus::Malformed) << receiver.last_error();
      if (status == PartStatus::Completed) {
        const std::uint32_t t = *receiver.latest_complete_tick();
        ASSERT_EQ(*receiver.state(t), truth.at(t)) << "tick " << t;
        ++checked;
      }
    }
    if (auto t = receiver.latest_complete_tick(); t && *t != acked_sent) {
      up.send(*seal(key, Direction::ClientToServer, 9, up_seq++, build_ack(*t)), now);
      acked_sent = *t;
    } else if (t && tick % 4 == 0) {  // acks are repeated, as Input.ack_tick would
      up.send(*seal(key, Direction::ClientToServer, 9, up_seq++, build_ack(*t)), now);
    }
    for (auto& d : up.receive(now)) {
      auto o = open(key, Direction::ClientToServer, d, &server_window);
      if (!o) continue;
      auto env = open_message(o->payload);
      ASSERT_TRUE(env);
      sender.acknowledge((*env)->message_as_Ack()->tick());
    }
  }
  const auto& st = receiver.stats();
  std::printf(
      "ticks %u, complete %zu, multi-part %zu, deltas %zu; parts applied %llu, "
      "duplicate %llu, stale %llu, no baseline %llu, evicted %llu; link lost %llu of %llu\n",
      kTicks, checked, multi_part_ticks, delta_ticks, static_cast<unsigned long long>(st.applied),
      static_cast<unsigned long long>(st.duplicate), static_cast<unsigned long long>(st.stale),
      static_cast<unsigned long long>(st.no_baseline), static_cast<unsigned long long>(st.evicted),
      static_cast<unsigned long long>(down.stats().lost),
      static_cast<unsigned long long>(down.stats().sent));
  EXPECT_EQ(st.malformed, 0u);
  EXPECT_GT(checked, kTicks / 2);
  EXPECT_GT(delta_ticks, kTicks * 3 / 4);
  EXPECT_GE(multi_part_ticks, 7u);
  // The current view: every entity known, and equal to the newest complete tick or newer.
  const std::uint32_t last = *receiver.latest_complete_tick();
  EXPECT_GE(last, kTicks - 3);
  for (std::uint32_t e = 0; e < 700; ++e) {
    ASSERT_TRUE(receiver.pose(e).has_value());
  }
  if (!sealed) {
    EXPECT_GT(st.duplicate, 10u);
  }
}

TEST(ProtocolSnapshot, LossyLinkReconstructsEveryCompleteTickExactly) {
  run_lossy_link(true);
}

TEST(ProtocolSnapshot, LossyLinkWithDuplicatesReachingTheReceiver) {
  run_lossy_link(false);
}

TEST(ProtocolSnapshot, StillSceneCostsOnlyTheHeader) {
  const PoseCodecConfig cfg = default_codec();
  SnapshotSender sender({.codec = cfg});
  SnapshotReceiver receiver({.codec = cfg});
  const auto poses = scene(901, 0, 0);
  auto first = sender.encode(1, 0, poses, kMaxDatagramPayload);
  ASSERT_TRUE(first);
  EXPECT_EQ(sender.last_stats().baseline_tick, 0u);
  EXPECT_EQ(sender.last_stats().sent, 901u);
  std::printf("full snapshot of 901 still bodies: %zu parts, %zu bytes (%.2f bytes/body)\n",
              first->size(), sender.last_stats().bytes, double(sender.last_stats().bytes) / 901);
  for (const auto& p : *first) {
    EXPECT_NE(receiver.apply_envelope(p), PartStatus::Malformed);
  }
  ASSERT_EQ(receiver.latest_complete_tick(), 1u);
  ASSERT_TRUE(sender.acknowledge(1));
  const std::size_t header_only =
      build_snapshot({.tick = 2, .baseline_tick = 1, .server_time_us = 2 * kTickUs}).size();
  for (std::uint32_t tick = 2; tick < 100; ++tick) {
    auto parts = sender.encode(tick, tick * kTickUs, poses, kMaxDatagramPayload);
    ASSERT_TRUE(parts);
    ASSERT_EQ(parts->size(), 1u);
    EXPECT_EQ(sender.last_stats().sent, 0u);
    EXPECT_EQ(sender.last_stats().data_bits, 0u);
    EXPECT_LE((*parts)[0].size(), header_only + 8) << "tick " << tick;
    ASSERT_EQ(receiver.apply_envelope((*parts)[0]), PartStatus::Completed);
    if (tick % 10 == 0) {
      ASSERT_TRUE(sender.acknowledge(tick));
    }
  }
  std::printf("still scene: %zu bytes per snapshot envelope (header only)\n", header_only);
  EXPECT_EQ(*receiver.state(99), *sender.state(99));
}

TEST(ProtocolSnapshot, PartsDecodeOnTheirOwn) {
  const PoseCodecConfig cfg = default_codec();
  SnapshotSender sender({.codec = cfg});
  SnapshotReceiver receiver({.codec = cfg});
  auto base_poses = scene(2000, 0, 0);
  auto first = sender.encode(1, 0, base_poses, kMaxDatagramPayload);
  ASSERT_TRUE(first);
  for (const auto& p : *first) receiver.apply_envelope(p);
  ASSERT_EQ(receiver.latest_complete_tick(), 1u);
  sender.acknowledge(1);

  const auto moved = scene(2000, 2000, 30);  // everything moves: many parts
  auto parts = sender.encode(2, kTickUs, moved, kMaxDatagramPayload);
  ASSERT_TRUE(parts);
  ASSERT_GE(parts->size(), 3u);
  for (const auto& p : *parts) EXPECT_LE(p.size(), kMaxDatagramPayload);
  // Drop part 1; the others apply, in reverse order, and each updates its own entities.
  std::vector<std::uint32_t> in_dropped;
  {
    auto env = open_message((*parts)[1]);
    ASSERT_TRUE(env);
    std::vector<std::pair<std::uint32_t, QuantisedPose>> recs;
    ASSERT_TRUE(
        decode_part(cfg, *(*env)->message_as_Snapshot(), receiver.state(1), 1u << 20, recs));
    for (const auto& r : recs) in_dropped.push_back(r.first);
  }
  ASSERT_FALSE(in_dropped.empty());
  for (std::size_t i = parts->size(); i-- > 0;) {
    if (i == 1) continue;
    EXPECT_EQ(receiver.apply_envelope((*parts)[i]), PartStatus::Applied);
    EXPECT_EQ(receiver.apply_envelope((*parts)[i]), PartStatus::Duplicate);
  }
  EXPECT_EQ(receiver.latest_complete_tick(), 1u);  // tick 2 is not complete: no Ack for it
  std::vector<std::uint8_t> dropped(2000, 0);
  for (auto e : in_dropped) dropped[e] = 1;
  for (std::uint32_t e = 0; e < 2000; ++e) {
    const auto want = quantise(cfg, dropped[e] ? base_poses[e].pose : moved[e].pose);
    ASSERT_EQ(*receiver.quantised_pose(e), want) << e;
  }
  // The next tick is still a delta against tick 1; it completes and repairs everything.
  auto next = sender.encode(3, 2 * kTickUs, moved, kMaxDatagramPayload);
  ASSERT_TRUE(next);
  EXPECT_EQ(sender.last_stats().baseline_tick, 1u);
  PartStatus last = PartStatus::Applied;
  for (const auto& p : *next) last = receiver.apply_envelope(p);
  EXPECT_EQ(last, PartStatus::Completed);
  EXPECT_EQ(*receiver.state(3), *sender.state(3));
  // Part 1 of tick 2 arriving late is stale now.
  EXPECT_EQ(receiver.apply_envelope((*parts)[1]), PartStatus::Stale);
}

TEST(ProtocolSnapshot, BaselinesAgeOutIntoFullSnapshots) {
  const PoseCodecConfig cfg = default_codec();
  SnapshotSender sender({.codec = cfg, .history_ticks = 16});
  const auto poses = scene(100, 10, 0);
  ASSERT_TRUE(sender.encode(1, 0, poses, kMaxDatagramPayload));
  ASSERT_TRUE(sender.acknowledge(1));
  for (std::uint32_t t = 2; t <= 17; ++t) {
    ASSERT_TRUE(sender.encode(t, 0, scene(100, 10, t), kMaxDatagramPayload));
    EXPECT_EQ(sender.last_stats().baseline_tick, 1u) << t;
  }
  ASSERT_TRUE(sender.encode(18, 0, scene(100, 10, 18), kMaxDatagramPayload));
  EXPECT_EQ(sender.last_stats().baseline_tick, 0u);  // tick 1 is 17 ticks old
  EXPECT_EQ(sender.last_stats().sent, 100u);
  EXPECT_FALSE(sender.acknowledge(1));   // stale ack: ignored
  EXPECT_FALSE(sender.acknowledge(99));  // unknown: ignored
  EXPECT_TRUE(sender.acknowledge(18));
  EXPECT_FALSE(sender.state(17).has_value());  // history before the ack is dropped
  // Misuse is an error, not a corrupt stream.
  EXPECT_FALSE(sender.encode(18, 0, poses, kMaxDatagramPayload));
  EXPECT_FALSE(sender.encode(0, 0, poses, kMaxDatagramPayload));
  std::vector<EntityPose> twice = {{1, {}}, {1, {}}};
  EXPECT_FALSE(sender.encode(30, 0, twice, kMaxDatagramPayload));
  EXPECT_FALSE(sender.encode(31, 0, poses, 64));
  sender.reset();
  ASSERT_TRUE(sender.encode(40, 0, poses, kMaxDatagramPayload));
  EXPECT_EQ(sender.last_stats().baseline_tick, 0u);
}

TEST(ProtocolSnapshot, BudgetDefersBodiesWithoutBreakingBaselines) {
  const PoseCodecConfig cfg = default_codec();
  SnapshotSender sender({.codec = cfg});
  SnapshotReceiver receiver({.codec = cfg});
  const auto poses = scene(500, 0, 0);
  // Bodies: at most 40 per tick, in the caller's order; the rest keep their baseline value.
  std::uint32_t tick = 1;
  std::size_t total_sent = 0;
  for (; tick < 40; ++tick) {
    auto parts = sender.encode(tick, 0, poses, kMaxDatagramPayload, {.max_bodies = 40});
    ASSERT_TRUE(parts);
    EXPECT_LE(sender.last_stats().sent, 40u);
    total_sent += sender.last_stats().sent;
    for (const auto& p : *parts) receiver.apply_envelope(p);
    ASSERT_EQ(receiver.latest_complete_tick(), tick);
    ASSERT_EQ(*receiver.state(tick), *sender.state(tick));
    sender.acknowledge(tick);
    if (sender.last_stats().changed == 0) break;
  }
  EXPECT_EQ(total_sent, 500u);
  EXPECT_EQ(*receiver.state(tick), quantised_state(cfg, poses));
  // Bytes: the parts together stay within the limit, whatever it is.
  const auto moved = scene(500, 500, 7);
  for (std::size_t limit : {200u, 600u, 1500u, 2500u, 4000u}) {
    auto parts = sender.encode(++tick, 0, moved, kMaxDatagramPayload, {.max_bytes = limit});
    ASSERT_TRUE(parts);
    EXPECT_LE(sender.last_stats().bytes, limit);
    EXPECT_GT(sender.last_stats().bytes, limit / 2);
    EXPECT_GT(sender.last_stats().deferred, 0u);
    for (const auto& p : *parts) receiver.apply_envelope(p);
    ASSERT_EQ(receiver.latest_complete_tick(), tick);
    EXPECT_EQ(*receiver.state(tick), *sender.state(tick));
    // Not acknowledged: the next limit re-sends against the same baseline.
  }
  // A zero budget still sends the header (the client can Ack and keep time).
  auto none = sender.encode(++tick, 0, moved, kMaxDatagramPayload, {.max_bodies = 0});
  ASSERT_TRUE(none);
  EXPECT_EQ(none->size(), 1u);
  EXPECT_EQ(sender.last_stats().sent, 0u);
}

TEST(ProtocolSnapshot, ReceiverCountsDropReasons) {
  const PoseCodecConfig cfg = default_codec();
  SnapshotReceiver receiver({.codec = cfg});
  const std::span<const std::uint8_t> data;  // no records, no bytes
  // A delta against a tick this client never had.
  EXPECT_EQ(receiver.apply_envelope(build_snapshot({.tick = 9, .baseline_tick = 5, .data = {}})),
            PartStatus::NoBaseline);
  EXPECT_EQ(receiver.stats().no_baseline, 1u);
  EXPECT_EQ(receiver.apply_envelope(build_snapshot({.tick = 10, .data = data})),
            PartStatus::Completed);
  EXPECT_EQ(receiver.apply_envelope(build_snapshot({.tick = 10, .data = data})),
            PartStatus::Duplicate);
  EXPECT_EQ(receiver.apply_envelope(build_snapshot({.tick = 8, .data = data})), PartStatus::Stale);
  // Records past the data, trailing bytes, wrong padding: malformed, and nothing changes.
  const std::uint8_t junk[] = {0x01, 0x00, 0x00};
  const std::uint8_t one[] = {0x01};  // entity 0, then no pose
  BitWriter bw;                       // one valid record, then a set padding bit
  bw.write_exp_golomb(0);
  write_pose(bw, cfg, quantise(cfg, vw::Pose{}));
  ASSERT_NE(bw.bit_count() % 8, 0u);
  auto pad = bw.take();
  pad.back() = static_cast<std::uint8_t>(pad.back() | 0x80);
  EXPECT_EQ(receiver.apply_envelope(build_snapshot({.tick = 11, .body_count = 0, .data = junk})),
            PartStatus::Malformed);
  EXPECT_EQ(receiver.apply_envelope(build_snapshot({.tick = 11, .body_count = 1, .data = one})),
            PartStatus::Malformed);
  EXPECT_EQ(receiver.apply_envelope(build_snapshot({.tick = 11, .body_count = 1, .data = pad})),
            PartStatus::Malformed);
  EXPECT_EQ(receiver.stats().malformed, 3u);
  EXPECT_FALSE(receiver.last_error().empty());
  EXPECT_EQ(receiver.latest_complete_tick(), 10u);
  // Siblings must agree on the baseline and the part count.
  EXPECT_EQ(receiver.apply_envelope(build_snapshot({.tick = 12, .part = 0, .part_count = 2})),
            PartStatus::Applied);
  EXPECT_EQ(receiver.apply_envelope(build_snapshot({.tick = 12, .part = 1, .part_count = 3})),
            PartStatus::Malformed);
  EXPECT_EQ(receiver.apply_envelope(build_snapshot({.tick = 12, .part = 1, .part_count = 2})),
            PartStatus::Completed);
}

TEST(ProtocolSnapshot, ExactModeRoundTrips) {
  PoseCodecConfig cfg;
  cfg.exact = true;
  SnapshotSender sender({.codec = cfg});
  SnapshotReceiver receiver({.codec = cfg});
  for (std::uint32_t t = 1; t < 20; ++t) {
    const auto poses = scene(200, 30, t);
    auto parts = sender.encode(t, 0, poses, kMaxDatagramPayload);
    ASSERT_TRUE(parts);
    for (const auto& p : *parts) receiver.apply_envelope(p);
    ASSERT_EQ(receiver.latest_complete_tick(), t);
    sender.acknowledge(t);
    for (const auto& ep : poses) {
      const auto got = *receiver.pose(ep.entity);
      ASSERT_EQ(got.p, ep.pose.p);
      ASSERT_EQ(got.q, ep.pose.q);
    }
  }
}

TEST(ProtocolSnapshot, RandomInputNeverCrashesTheReceiver) {
  const PoseCodecConfig cfg = default_codec();
  SnapshotSender sender({.codec = cfg});
  SnapshotReceiver receiver({.codec = cfg, .max_entities = 4096});
  auto first = sender.encode(1, 0, scene(300, 0, 0), kMaxDatagramPayload);
  for (const auto& p : *first) receiver.apply_envelope(p);
  ASSERT_EQ(receiver.latest_complete_tick(), 1u);
  sender.acknowledge(1);
  auto delta = sender.encode(2, 0, scene(300, 300, 5), kMaxDatagramPayload);
  std::mt19937 rng(31337);
  std::size_t applied = 0;
  for (int i = 0; i < 5000; ++i) {
    Bytes data(rng() % 200);
    for (auto& b : data) b = static_cast<std::uint8_t>(rng());
    if (i % 3 == 0 && !delta->empty()) {  // mutate a real part's records
      auto env = open_message((*delta)[0]);
      const auto* s = (*env)->message_as_Snapshot();
      data.assign(s->data()->begin(), s->data()->end());
      data[rng() % data.size()] ^= static_cast<std::uint8_t>(1u << (rng() % 8));
    }
    const std::uint32_t tick = 2 + static_cast<std::uint32_t>(rng() % 50);
    const auto part = build_snapshot({.tick = tick,
                                      .baseline_tick = rng() % 2 ? 1u : 0u,
                                      .part = 0,
                                      .part_count = static_cast<std::uint16_t>(1 + rng() % 2),
                                      .body_count = static_cast<std::uint32_t>(rng() % 40),
                                      .data = data});
    const auto s = receiver.apply_envelope(part);
    if (s == PartStatus::Applied || s == PartStatus::Completed) ++applied;
    Bytes raw(rng() % 120);
    for (auto& b : raw) b = static_cast<std::uint8_t>(rng());
    EXPECT_EQ(receiver.apply_envelope(raw), PartStatus::Malformed);
  }
  EXPECT_GT(receiver.stats().malformed, 5000u);
  std::printf("fuzz: %zu of 5000 random parts decoded as valid records\n", applied);
}

}  // namespace
