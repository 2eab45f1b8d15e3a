// The handoff engine over a real nats-server (server/src/region/link.cpp, wire.cpp): a body
// thrown from one region into the next changes owner with a continuous pose, border ghosts go
// both ways, and garbage or hostile bytes on a region's subject are dropped and counted.
#include <chrono>
#include <map>

#include <gtest/gtest.h>

#include "region/nats_process.hpp"
#include "vw/server/region/link.hpp"

namespace {

using namespace vw::server::region;
using vw::Vec3;

RegionMap two_regions() {
  RegionMap map;
  map.path = "test";
  map.margin = 1.0f;
  map.regions = {{"west", {-30, -10}, {-10, 10}}, {"centre", {-10, -10}, {10, 10}}};
  return map;
}

// A connection to the test's nats-server.
vw::Result<std::unique_ptr<Bus>> bus_to(const vwtest::NatsServer& nats) {
  BusOptions o;
  o.url = nats.url();
  return Bus::connect(o);
}

struct Node {
  std::unique_ptr<Bus> bus;
  std::unique_ptr<HandoffEngine> engine;
  std::unique_ptr<HandoffLink> link;
  std::map<std::uint32_t, BodyState> bodies;
  std::vector<GhostBatch> ghosts;
  std::size_t ghost_bodies = 0;
};

TEST(RegionLink, ABodyCrossesOverTheBusWithOneOwnerAndAContinuousPose) {
  vwtest::NatsServer nats;
  VW_REQUIRE_NATS(nats);
  const RegionMap map = two_regions();
  BodyState thrown;
  thrown.pose.p = Vec3(-12.0f, 1.0f, 0.0f);
  thrown.linear = Vec3(6.0f, 0.0f, 0.0f);
  const std::vector<std::uint32_t> owners = {0};
  Node nodes[2];
  for (std::uint32_t r = 0; r < 2; ++r) {
    auto bus = bus_to(nats);
    ASSERT_TRUE(bus) << bus.error().message;
    nodes[r].bus = std::move(*bus);
    nodes[r].engine = std::make_unique<HandoffEngine>(map, r, owners);
    nodes[r].link = std::make_unique<HandoffLink>(*nodes[r].bus, map, r);
    ASSERT_TRUE(nodes[r].link->start());
  }
  nodes[0].bodies[0] = thrown;
  // Garbage and a hostile offer (from a region that does not own the model) on centre's subject.
  const std::vector<std::uint8_t> garbage = {1, 2, 3, 4, 5, 6, 7, 8, 9};
  ASSERT_TRUE(nodes[0].bus->publish(handoff_subject("centre"), garbage));
  HandoffMessage hostile{HandoffKind::Offer, 99, 1, 1, 0, thrown, {}};
  hostile.state.pose.p.x = 0;
  hostile.from = 0;
  hostile.to = 1;
  hostile.model = 7;  // no such model
  ASSERT_TRUE(nodes[0].bus->publish(handoff_subject("centre"), encode(hostile)));
  std::optional<BodyState> released_at;
  bool continuous = true;
  int held_ticks = 0;  // ticks west held the offered body still (none on a quick bus)
  const auto start = std::chrono::steady_clock::now();
  std::uint64_t tick = 0;
  while (!nodes[1].engine->owns(0) || nodes[0].engine->pending() > 0) {
    const double now =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    ASSERT_LT(now, 5.0) << "the handoff did not finish in 5 s";
    ++tick;
    for (auto& n : nodes) {
      std::vector<IndexedBody> owned;
      for (auto& [m, s] : n.bodies) {
        if (!n.engine->frozen(m)) {
          s.pose.p += s.linear / 60.0f;
        } else {
          ++held_ticks;
        }
        owned.emplace_back(m, s);
      }
      n.engine->tick(now, owned);
      n.link->publish_ghosts(tick, owned, now);
      n.link->pump(*n.engine, now, n.ghosts);
      for (const auto& g : n.ghosts) n.ghost_bodies += g.bodies.size();
      n.ghosts.clear();
      HandoffEvents e = n.engine->take_events();
      for (auto m : e.released) {
        released_at = n.bodies.at(m);
        n.bodies.erase(m);
      }
      // Centre goes on from where west let it go (west kept moving it while it offered it).
      for (auto& [m, s] : e.adopted) {
        continuous = continuous && released_at && released_at->pose.p == s.pose.p;
        n.bodies[m] = s;
      }
    }
    const int owning = nodes[0].engine->owns(0) + nodes[1].engine->owns(0);
    ASSERT_LE(owning, 1);
    if (owning == 0) {
      ASSERT_TRUE(nodes[0].engine->in_transit(0));
    }
    nodes[1].bus->wait(1.0 / 120);
  }
  EXPECT_TRUE(continuous);
  // West kept it moving while it waited for the Accept (a bus trip here: well under hold_after).
  EXPECT_EQ(held_ticks, 0);
  EXPECT_TRUE(nodes[1].bodies.contains(0));
  EXPECT_FALSE(nodes[0].bodies.contains(0));
  EXPECT_EQ(nodes[1].bodies.at(0).linear, thrown.linear);
  EXPECT_EQ(nodes[1].link->counters().malformed, 1u);
  EXPECT_EQ(nodes[1].engine->counters().refused, 1u);
  EXPECT_EQ(nodes[1].engine->counters().in, 1u);
  EXPECT_EQ(nodes[0].engine->counters().out, 1u);
  // Ghosts went to centre while west owned it near the border (from x = -11 on).
  EXPECT_GT(nodes[1].ghost_bodies, 0u);
  EXPECT_GT(nodes[0].link->counters().ghosts_sent, 0u);
  EXPECT_GT(nodes[0].bus->stats().bytes_out, 0u);
  std::printf("handoff over the bus finished %llu ticks after the throw; held %d ticks\n",
              static_cast<unsigned long long>(tick), held_ticks);
}

// A border body asleep is sent once as it falls asleep, then once a second (kSleepingGhostRefresh)
// until it wakes; awake, every tick. What a sleeping pile at a border costs on the bus.
TEST(RegionLink, SleepingBorderBodiesAreNotResentEveryTick) {
  vwtest::NatsServer nats;
  VW_REQUIRE_NATS(nats);
  const RegionMap map = two_regions();
  auto bus = bus_to(nats);
  ASSERT_TRUE(bus) << bus.error().message;
  HandoffLink link(**bus, map, 0);
  BodyState s;
  s.pose.p = Vec3(-10.5f, 0.5f, 0.0f);  // within centre's margin
  s.sleeping = true;
  std::vector<IndexedBody> owned{{0, s}};
  double now = 0;
  for (std::uint64_t tick = 1; tick <= 120; ++tick, now += 1.0 / 60) {  // 2 s asleep
    link.publish_ghosts(tick, owned, now);
  }
  EXPECT_EQ(link.counters().ghosts_sent, 2u);  // at 0 s and at 1 s
  owned[0].second.sleeping = false;
  for (std::uint64_t tick = 121; tick <= 180; ++tick, now += 1.0 / 60) {  // 1 s awake
    link.publish_ghosts(tick, owned, now);
  }
  EXPECT_EQ(link.counters().ghosts_sent, 62u);
  owned[0].second.sleeping = true;  // asleep again: sent once at once
  link.publish_ghosts(181, owned, now);
  link.publish_ghosts(182, owned, now + 1.0 / 60);
  EXPECT_EQ(link.counters().ghosts_sent, 63u);
}

// A body that leaves the neighbour's margin awake (rolling away from the border inside its own
// region) is sent on until it falls asleep, then once more asleep, then no more: the
// neighbour's copy ends where it came to rest, not where it left the margin. One far from the
// border goes at 4 Hz while awake.
TEST(RegionLink, ABodyLeavingTheMarginAwakeIsSentUntilItSleeps) {
  vwtest::NatsServer nats;
  VW_REQUIRE_NATS(nats);
  const RegionMap map = two_regions();  // margin 1 m at x = -10
  auto bus = bus_to(nats);
  ASSERT_TRUE(bus) << bus.error().message;
  HandoffLink link(**bus, map, 0);
  BodyState s;
  s.pose.p = Vec3(-10.5f, 0.5f, 0.0f);  // within centre's margin
  s.linear = Vec3(-3.0f, 0.0f, 0.0f);   // rolling west, away from the border
  std::vector<IndexedBody> owned{{0, s}};
  double now = 0;
  std::uint64_t tick = 0;
  for (; tick < 60; ++tick, now += 1.0 / 60) {  // 1 s: from x = -10.5 to -13.5
    link.publish_ghosts(tick, owned, now);
    owned[0].second.pose.p.x += owned[0].second.linear.x / 60.0f;
  }
  EXPECT_LT(owned[0].second.pose.p.x, -11.5f);  // well out of the margin
  EXPECT_EQ(link.counters().ghosts_sent, 60u);  // every tick, in the margin or not
  owned[0].second.linear = Vec3(0.0f);
  owned[0].second.sleeping = true;
  for (int i = 0; i < 120; ++i, ++tick, now += 1.0 / 60) link.publish_ghosts(tick, owned, now);
  EXPECT_EQ(link.counters().ghosts_sent, 61u);  // its resting state once, then nothing
  // A body far from the border is sent at 4 Hz (kFarGhostInterval) while awake: 4 in a second;
  // asleep, its resting state once, then nothing.
  BodyState far;
  far.pose.p = Vec3(-20.0f, 0.5f, 0.0f);
  far.linear = Vec3(1.0f, 0.0f, 0.0f);
  std::vector<IndexedBody> other{{1, far}};
  for (int i = 0; i < 60; ++i, ++tick, now += 1.0 / 60) link.publish_ghosts(tick, other, now);
  EXPECT_EQ(link.counters().ghosts_sent, 65u);
  other[0].second.linear = Vec3(0.0f);
  other[0].second.sleeping = true;
  for (int i = 0; i < 120; ++i, ++tick, now += 1.0 / 60) link.publish_ghosts(tick, other, now);
  EXPECT_EQ(link.counters().ghosts_sent, 66u);
  // One asleep from the start (the world file's pile) is never sent: the neighbour has it there.
  BodyState resting;
  resting.pose.p = Vec3(-25.0f, 0.5f, 0.0f);
  resting.sleeping = true;
  const std::vector<IndexedBody> pile{{2, resting}};
  for (int i = 0; i < 60; ++i, ++tick, now += 1.0 / 60) link.publish_ghosts(tick, pile, now);
  EXPECT_EQ(link.counters().ghosts_sent, 66u);
}

TEST(RegionWire, EveryMessageRoundTripsAndTruncationsAreRefused) {
  HandoffMessage m{HandoffKind::Release, 0x1000000000002ull, 2, 1, 41, {}, "why"};
  m.state.pose.q = vw::Quat{0.5f, 0.5f, -0.5f, 0.5f};
  m.state.pose.p = Vec3(1, 2, 3);
  m.state.linear = Vec3(-4, 5, 6);
  m.state.angular = Vec3(0.1f, 0.2f, 0.3f);
  m.state.sleeping = true;
  const auto bytes = encode(m);
  auto back = decode(bytes);
  ASSERT_TRUE(back) << back.error().message;
  const auto& h = std::get<HandoffMessage>(*back);
  EXPECT_EQ(h.kind, m.kind);
  EXPECT_EQ(h.id, m.id);
  EXPECT_EQ(h.from, 2u);
  EXPECT_EQ(h.to, 1u);
  EXPECT_EQ(h.model, 41u);
  EXPECT_EQ(h.state.pose.q, m.state.pose.q);
  EXPECT_EQ(h.state.pose.p, m.state.pose.p);
  EXPECT_EQ(h.state.linear, m.state.linear);
  EXPECT_EQ(h.state.angular, m.state.angular);
  EXPECT_TRUE(h.state.sleeping);
  EXPECT_EQ(h.reason, "why");
  GhostBatch g{1, 77, {{3, m.state}, {9, {}}}};
  auto ghosts = decode(encode(g));
  ASSERT_TRUE(ghosts);
  const auto& gb = std::get<GhostBatch>(*ghosts);
  EXPECT_EQ(gb.from, 1u);
  EXPECT_EQ(gb.tick, 77u);
  ASSERT_EQ(gb.bodies.size(), 2u);
  EXPECT_EQ(gb.bodies[1].first, 9u);
  EXPECT_EQ(gb.bodies[0].second.pose.p, m.state.pose.p);
  auto query = decode(encode(OwnersQuery{5, 0, 2, "vw.owners.t"}));
  ASSERT_TRUE(query);
  EXPECT_EQ(std::get<OwnersQuery>(*query).reply, "vw.owners.t");
  EXPECT_EQ(std::get<OwnersQuery>(*query).to, 2u);
  auto answer = decode(encode(OwnersAnswer{5, 2, 0, {1, 4, 4000}, {7}}));
  ASSERT_TRUE(answer);
  EXPECT_EQ(std::get<OwnersAnswer>(*answer).owned, (std::vector<std::uint32_t>{1, 4, 4000}));
  EXPECT_EQ(std::get<OwnersAnswer>(*answer).believed_yours, std::vector<std::uint32_t>{7});
  EXPECT_EQ(std::get<OwnersAnswer>(*answer).from, 2u);
  for (std::size_t n = 0; n < bytes.size(); ++n) {
    EXPECT_FALSE(decode(std::span(bytes).first(n))) << "truncated to " << n << " bytes";
  }
}

}  // namespace
