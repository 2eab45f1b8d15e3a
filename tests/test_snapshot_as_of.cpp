// Snapshot values "as of" the tick that set them (docs/PROTOCOL.md, section 7): a deferred
// entity's inherited, older baseline value never takes back a newer pose the client was shown
// (receiver.pose, nor what ClientSession pushes into its interpolation buffer), a real return to
// the baseline's pose is told by Snapshot.repeated, and old and new peers still work together.
#include <algorithm>
#include <array>
#include <cstdio>
#include <map>
#include <memory>
#include <optional>
#include <random>
#include <vector>

#include <gtest/gtest.h>

#include "netsim.hpp"
#include "vw/client/session.hpp"
#include "vw/net/channel.hpp"
#include "vw/net/datagram.hpp"
#include "vw/net/frames.hpp"
#include "vw/net/snapshot.hpp"
#include "vw/net/token.hpp"

namespace {

using namespace vw::net;
using Bytes = std::vector<std::uint8_t>;

constexpr std::uint64_t kTickUs = 16'667;

// Entity poses told apart by x alone (1 cm steps: exact after quantisation).
EntityPose at_x(std::uint32_t e, int step) {
  return {e, vw::Pose::translation({0.01f * float(step), 1.0f, float(e)})};
}
int step_of(const vw::Pose& p) {
  return static_cast<int>(std::lround(p.p.x / 0.01f));
}

// A ClientSession joined to a closed server whose session keys are known (as the fuzz driver,
// fuzz/session_script.hpp): the test seals what the server would send.
class JoinedClient {
 public:
  JoinedClient(bool snapshot_as_of, std::uint32_t entities) : key_(make_key()) {
    vw::client::ClientOptions opt;
    opt.name = "as-of";
    ConnectToken token;
    token.claims.client_id = 7;
    token.claims.server = "127.0.0.1:28777";
    token.claims.user = "as-of";
    token.claims.client_to_server = token.claims.server_to_client = key_;
    token.private_part.assign(64, 1);
    opt.auth_token = encode_token(token);
    session_ =
        std::make_unique<vw::client::ClientSession>(opt, std::make_shared<vw::client::MeshCache>());
    frames_ = FrameSealer(key_, Direction::ServerToClient);
    session_->on_connected(now_);
    session_->on_tcp_bytes(*frame(build_accept({}), kMaxFrameBytes), now_);
    WelcomeInfo w;
    w.client_id = 7;
    w.udp_port = 28778;
    w.snapshot_as_of = snapshot_as_of;
    tcp(build_welcome(w));
    std::vector<CatalogueEntryInfo> entries;
    for (std::uint32_t e = 0; e < entities; ++e) {
      entries.push_back({.model_id = 100 + e, .entity = e, .name = "body"});
    }
    tcp(build_catalogue(1, entries));
  }
  vw::client::ClientSession& session() { return *session_; }
  void snapshot(const Bytes& part, std::int64_t now_us) {
    now_ = now_us;
    auto d = seal(key_, Direction::ServerToClient, session_->client_id(), sequence_++, part);
    ASSERT_TRUE(d);
    session_->on_datagram(*d, now_);
    (void)session_->take_datagrams();
    (void)session_->take_tcp_bytes();
    (void)session_->take_events();
  }
  // What the session last pushed into its interpolation buffer for the entity.
  std::optional<vw::Pose> pushed(std::uint32_t e) const {
    const auto t = session_->buffer().newest_server_time_us();
    if (!t) return std::nullopt;
    return session_->buffer().pose_at(e, *t);
  }

 private:
  static SessionKey make_key() {
    std::array<std::uint8_t, 32> k{};
    for (std::size_t i = 0; i < k.size(); ++i) k[i] = static_cast<std::uint8_t>(0x40 + i);
    return *SessionKey::from_bytes(k);
  }
  void tcp(const Bytes& env) {
    auto f = frames_.seal(env, kMaxMeshesFrameBytes);
    ASSERT_TRUE(f);
    session_->on_tcp_bytes(*f, now_);
  }
  SessionKey key_;
  FrameSealer frames_;
  std::unique_ptr<vw::client::ClientSession> session_;
  std::int64_t now_ = 1'000'000;
  std::uint64_t sequence_ = 0;
};

void deliver(SnapshotReceiver& r, const std::vector<Bytes>& parts) {
  for (const auto& p : parts) {
    const auto st = r.apply_envelope(p);
    ASSERT_NE(st, PartStatus::Malformed) << r.last_error();
  }
}

std::vector<Bytes> encode(SnapshotSender& s, std::uint32_t tick, std::vector<EntityPose> poses,
                          const SnapshotLimits& limits = {}) {
  auto parts = s.encode(tick, tick * kTickUs, poses, kMaxDatagramPayload, limits);
  EXPECT_TRUE(parts) << parts.error().message;
  return parts ? *parts : std::vector<Bytes>{};
}

// A -> C -> A with the C tick unacknowledged: the delta against A cannot say "A", the repeat does.
TEST(SnapshotAsOf, ReturnToTheBaselinePoseIsRepeated) {
  for (const bool repeat : {true, false}) {
    SnapshotSender sender({.codec = default_codec(), .repeat_baseline = repeat});
    SnapshotReceiver as_of({.codec = default_codec(), .as_of = true});
    SnapshotReceiver old({.codec = default_codec()});
    const auto send = [&](std::uint32_t tick, int x) {
      const auto parts = encode(sender, tick, {at_x(0, x), at_x(1, 500)});
      deliver(as_of, parts);
      deliver(old, parts);
    };
    send(1, 0);  // A
    ASSERT_TRUE(sender.acknowledge(1));
    send(2, 100);  // C, its ack lost
    ASSERT_EQ(step_of(*as_of.pose(0)), 100);
    send(3, 0);  // back at A
    EXPECT_EQ(sender.last_stats().repeated, repeat ? 1u : 0u);
    EXPECT_EQ(sender.last_stats().sent, 0u);
    EXPECT_EQ(step_of(*old.pose(0)), 0);  // today's receiver: the complete state
    // Without the repeat (a server before Welcome.snapshot_as_of) an as-of client would keep C:
    // why it follows the rule only when the Welcome says so.
    EXPECT_EQ(step_of(*as_of.pose(0)), repeat ? 0 : 100) << "repeat " << repeat;
    EXPECT_EQ(*as_of.state(3), *old.state(3));  // the same state either way
    // Once tick 3 is acknowledged nothing is pending otherwise: no more repeats.
    ASSERT_TRUE(sender.acknowledge(3));
    send(4, 0);
    EXPECT_EQ(sender.last_stats().repeated, 0u);
  }
}

// A deferred entity keeps its baseline value in the state of a tick: older than what a newer,
// unacknowledged tick showed. The as-of receiver and client keep the newer one.
TEST(SnapshotAsOf, DeferredEntityDoesNotStepBack) {
  SnapshotSender sender({.codec = default_codec(), .repeat_baseline = true});
  SnapshotReceiver as_of({.codec = default_codec(), .as_of = true});
  SnapshotReceiver old({.codec = default_codec()});
  JoinedClient client(true, 2), old_client(false, 2);
  const auto send = [&](std::uint32_t tick, std::vector<EntityPose> poses,
                        const SnapshotLimits& limits) {
    const auto parts = encode(sender, tick, std::move(poses), limits);
    deliver(as_of, parts);
    deliver(old, parts);
    for (const auto& p : parts) {
      client.snapshot(p, 1'000'000 + tick * kTickUs);
      old_client.snapshot(p, 1'000'000 + tick * kTickUs);
    }
  };
  const SnapshotLimits one{.max_bodies = 1};  // one record a tick
  send(1, {at_x(0, 0), at_x(1, 0)}, {});
  ASSERT_TRUE(sender.acknowledge(1));
  send(2, {at_x(0, 10), at_x(1, 10)}, one);  // body 0 sent, 1 deferred; the ack is lost
  ASSERT_EQ(sender.last_stats().deferred, 1u);
  send(3, {at_x(1, 20), at_x(0, 20)}, one);  // body 1 sent, 0 deferred: its value is tick 1's
  ASSERT_EQ(sender.last_stats().deferred, 1u);
  ASSERT_EQ(old.latest_complete_tick(), 3u);
  EXPECT_EQ(step_of(*old.pose(0)), 0);  // the fault: back to tick 1's pose
  EXPECT_EQ(step_of(*as_of.pose(0)), 10);
  EXPECT_EQ(step_of(*as_of.pose(1)), 20);
  EXPECT_EQ(step_of(*old_client.pushed(0)), 0);  // today's client steps back too
  EXPECT_EQ(step_of(*client.pushed(0)), 10);
  EXPECT_EQ(step_of(*client.pushed(1)), 20);
}

// Through a seeded lossy, reordering, duplicating link with a budget that defers bodies: the
// pose shown never goes back to an older tick's, and once the motion stops it is the server's.
constexpr std::uint32_t kBodies = 40, kMoving = 400;

struct LossyRun {
  bool as_of_client = true;  // Welcome.snapshot_as_of
  bool repeat = true;        // the server lists Snapshot.repeated (false: an older server)
  std::uint64_t seed = 1;
  double loss = 0.15, ack_loss = 0.3;
  std::size_t budget = 150;   // snapshot bytes per tick
  std::uint32_t ticks = 520;  // still from kMoving on: time to converge
};

// `returns`: the forward movers' steps back, in receiver.pose and in what the session pushed.
void run_lossy(const LossyRun& run, std::size_t& returns) {
  const PoseCodecConfig cfg = default_codec();
  SnapshotSender sender({.codec = cfg, .repeat_baseline = run.repeat});
  SnapshotReceiver receiver({.codec = cfg, .as_of = run.as_of_client});
  JoinedClient client(run.as_of_client, kBodies);
  vwtest::NetSim down({.latency_us = 30'000,
                       .jitter_us = 25'000,
                       .loss = run.loss,
                       .duplicate = 0.1,
                       .reorder = 0.1,
                       .reorder_delay_us = 40'000,
                       .seed = run.seed});
  vwtest::NetSim up(
      {.latency_us = 30'000, .jitter_us = 25'000, .loss = run.ack_loss, .seed = run.seed + 1});
  std::mt19937 rng(static_cast<std::uint32_t>(run.seed));
  // Each body's step (x in cm) per tick: forward movers, and every fourth a returner that goes
  // out and back to where it was (A -> C -> A), so its shown steps are not monotonic by design.
  const auto step_at = [](std::uint32_t e, std::uint32_t tick) {
    const std::uint32_t t = std::min(tick, kMoving);
    if (e % 4 == 3) return int((t / (3 + e % 5)) % 2) * (50 + int(e));
    return int(t * (1 + e % 3));
  };
  std::vector<int> shown(kBodies, -1), pushed(kBodies, -1);
  std::size_t repeated = 0, deferred = 0, checked = 0;
  returns = 0;
  std::uint32_t acked_sent = 0;
  for (std::uint32_t tick = 1; tick <= run.ticks; ++tick) {
    const std::uint64_t now = tick * kTickUs;
    std::vector<EntityPose> poses;
    for (std::uint32_t e = 0; e < kBodies; ++e) poses.push_back(at_x(e, step_at(e, tick)));
    std::shuffle(poses.begin(), poses.end(), rng);  // the priority changes every tick
    const auto parts = encode(sender, tick, poses, {.max_bytes = run.budget});
    repeated += sender.last_stats().repeated;
    deferred += sender.last_stats().deferred;
    for (const auto& p : parts) down.send(p, now);
    for (auto& d : down.receive(now)) {
      const auto st = receiver.apply_envelope(d);
      ASSERT_NE(st, PartStatus::Malformed) << receiver.last_error();
      client.snapshot(d, static_cast<std::int64_t>(1'000'000 + now));
      for (std::uint32_t e = 0; e < kBodies; ++e) {
        const auto r = receiver.pose(e);
        const auto b = client.pushed(e);
        for (const auto& [value, last] : {std::pair{r, &shown[e]}, std::pair{b, &pushed[e]}}) {
          if (!value) continue;
          const int s = step_of(*value);
          // A forward mover's shown step only grows.
          if (e % 4 != 3 && s < *last) ++returns;
          *last = s;
          ++checked;
        }
      }
    }
    if (auto t = receiver.latest_complete_tick(); t && (*t != acked_sent || tick % 4 == 0)) {
      up.send(build_ack(*t), now);
      acked_sent = *t;
    }
    for (auto& d : up.receive(now)) {
      auto env = open_message(d);
      ASSERT_TRUE(env);
      sender.acknowledge((*env)->message_as_Ack()->tick());
    }
  }
  std::printf(
      "seed %llu, as of %d, repeat %d: %zu checks, %zu returns, %zu repeated, %zu deferred\n",
      static_cast<unsigned long long>(run.seed), int(run.as_of_client), int(run.repeat), checked,
      returns, repeated, deferred);
  EXPECT_GT(deferred, 1000u);  // the budget defers bodies all the time
  EXPECT_GT(checked, 10'000u);
  // Still since kMoving, the link clear: the server's poses exactly, both views.
  for (std::uint32_t e = 0; e < kBodies; ++e) {
    ASSERT_TRUE(receiver.pose(e)) << e;
    ASSERT_TRUE(client.pushed(e)) << e;
    EXPECT_EQ(step_of(*receiver.pose(e)), step_at(e, kMoving)) << "entity " << e;
    EXPECT_EQ(step_of(*client.pushed(e)), step_at(e, kMoving)) << "entity " << e;
  }
  EXPECT_EQ(repeated > 0, run.repeat);
}

std::size_t lossy_returns(const LossyRun& run) {
  std::size_t returns = 0;
  run_lossy(run, returns);
  return returns;
}

TEST(SnapshotAsOf, LossyLinkNeverShowsAnOlderPose) {
  for (std::uint64_t seed = 1; seed <= 12; ++seed) {
    EXPECT_EQ(lossy_returns({.seed = seed}), 0u) << "seed " << seed;
  }
  // Harsher: more loss, most acks lost, a smaller budget, longer to converge. (Seeds 67 and 147
  // once caught an acknowledged state that inherited an older value than the one before it.)
  for (const std::uint64_t seed : {67u, 147u, 5u}) {
    EXPECT_EQ(
        lossy_returns({.seed = seed, .loss = 0.35, .ack_loss = 0.6, .budget = 130, .ticks = 1400}),
        0u)
        << "seed " << seed;
  }
}

// An old client (no Welcome.snapshot_as_of) of the new server decodes every part, ignores the
// repeats, converges, and shows today's returns (what this fix is for).
TEST(SnapshotAsOf, OldClientOfTheNewServerKeepsTodaysBehaviour) {
  EXPECT_GT(lossy_returns({.as_of_client = false, .seed = 3}), 0u);
}

// The new client of an older server (no Welcome.snapshot_as_of, no repeats): today's behaviour,
// and it converges. (With the as-of rule it could not: a return to the baseline pose is unsaid.)
TEST(SnapshotAsOf, NewClientOfAnOldServerKeepsTodaysBehaviour) {
  EXPECT_GT(lossy_returns({.as_of_client = false, .repeat = false, .seed = 3}), 0u);
}

// The as-of receiver checks the list: only entities its baseline holds, not also sent.
TEST(SnapshotAsOf, MalformedRepeatsAreRefused) {
  SnapshotSender sender({.codec = default_codec(), .repeat_baseline = true});
  SnapshotReceiver r({.codec = default_codec(), .as_of = true});
  deliver(r, encode(sender, 1, {at_x(0, 0)}));
  ASSERT_TRUE(sender.acknowledge(1));
  const auto part = [&](std::uint32_t tick, std::uint32_t baseline,
                        std::vector<std::uint32_t> repeated) {
    return build_snapshot(
        {.tick = tick, .baseline_tick = baseline, .part_count = 1, .repeated = repeated});
  };
  EXPECT_EQ(r.apply_envelope(part(2, 1, {5})), PartStatus::Malformed);  // not in the baseline
  EXPECT_NE(r.last_error().find("Snapshot.repeated"), std::string::npos) << r.last_error();
  EXPECT_EQ(r.apply_envelope(part(2, 0, {0})), PartStatus::Malformed);     // a full snapshot
  EXPECT_EQ(r.apply_envelope(part(2, 1, {0, 0})), PartStatus::Malformed);  // not ascending
  EXPECT_EQ(r.apply_envelope(part(2, 1, {0})), PartStatus::Completed);
  EXPECT_EQ(r.state(2)->set_by_tick, std::vector<std::uint32_t>{0});
  // An old receiver ignores the list (it is not its baseline's business).
  SnapshotSender sender2({.codec = default_codec()});
  SnapshotReceiver old({.codec = default_codec()});
  deliver(old, encode(sender2, 1, {at_x(0, 0)}));
  EXPECT_EQ(old.apply_envelope(part(2, 1, {5})), PartStatus::Completed);
}

}  // namespace
