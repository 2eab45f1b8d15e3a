// The handoff protocol (server/src/region/handoff.cpp) as pure logic: three regions in a row,
// bodies moving across their borders, messages through a simulated bus that loses, repeats and
// delays them (seeded, so every run is the same). Every tick: at most one owner per model, and
// none only while it is in a Release in transit; a body goes on on the far side exactly from
// where its old owner let it go (it kept moving while offered). Then the neighbour down, and
// hostile or malformed peer messages.
#include <algorithm>
#include <map>
#include <random>

#include <gtest/gtest.h>

#include "vw/server/region/handoff.hpp"

namespace {

using namespace vw::server::region;
using vw::Vec3;

RegionMap three_in_a_row() {
  RegionMap map;
  map.path = "test";
  map.margin = 2.0f;
  map.regions = {{"west", {-30, -10}, {-10, 10}},
                 {"centre", {-10, -10}, {10, 10}},
                 {"east", {10, -10}, {30, 10}}};
  return map;
}

BodyState at(float x, float vx) {
  BodyState s;
  s.pose.p = Vec3(x, 0.5f, 0.0f);
  s.linear = Vec3(vx, 0, 0);
  return s;
}

// Three engines, each "simulating" its bodies as straight lines bouncing off x = +-29, and a
// bus between them that drops, repeats and delays messages (border ghosts included).
struct Cluster {
  RegionMap map = three_in_a_row();
  std::vector<HandoffEngine> engines;
  std::vector<std::map<std::uint32_t, BodyState>> bodies;  // what each region holds
  std::map<std::uint32_t, BodyState> frozen_at;            // model -> state it waits in
  std::map<std::uint32_t, BodyState> released_at;          // model -> its old owner's last state
  struct InFlight {
    int due;
    HandoffMessage m;
  };
  std::vector<InFlight> bus;
  std::mt19937 rng{12345};
  double loss = 0, repeat = 0;
  int max_delay = 3;
  std::vector<bool> down = {false, false, false};  // a region that receives nothing
  int tick_no = 0;
  std::size_t continuity_errors = 0;

  explicit Cluster(const std::vector<BodyState>& start) {
    std::vector<std::uint32_t> owners;
    for (const auto& s : start)
      owners.push_back(static_cast<std::uint32_t>(map.owner_of(s.pose.p)));
    bodies.resize(3);
    for (std::uint32_t r = 0; r < 3; ++r) engines.emplace_back(map, r, owners);
    for (std::uint32_t m = 0; m < start.size(); ++m) bodies[owners[m]][m] = start[m];
  }
  void apply_events(std::uint32_t r) {
    HandoffEvents e = engines[r].take_events();
    for (auto m : e.frozen) frozen_at[m] = bodies[r].at(m);
    for (auto m : e.thawed) frozen_at.erase(m);
    for (auto m : e.released) {
      released_at[m] = bodies[r].at(m);
      bodies[r].erase(m);
    }
    for (auto& [m, s] : e.adopted) {
      // Continuity: the body goes on from exactly where its old owner let it go (where it
      // waited, if it was held).
      if (!released_at.contains(m) || released_at[m].pose.p != s.pose.p ||
          released_at[m].linear != s.linear) {
        ++continuity_errors;
      }
      if (frozen_at.contains(m) && frozen_at[m].pose.p != s.pose.p) ++continuity_errors;
      frozen_at.erase(m);
      released_at.erase(m);
      bodies[r][m] = s;
    }
    std::uniform_real_distribution<double> u(0, 1);
    std::uniform_int_distribution<int> delay(1, max_delay);
    for (auto& m : engines[r].take_outbox()) {
      if (u(rng) < loss) continue;
      const int copies = u(rng) < repeat ? 2 : 1;
      for (int c = 0; c < copies; ++c) bus.push_back({tick_no + delay(rng), m});
    }
  }
  void step() {
    ++tick_no;
    const double now = tick_no / 60.0;
    for (std::uint32_t r = 0; r < 3; ++r) {
      std::vector<std::pair<std::uint32_t, BodyState>> owned;
      for (auto& [m, s] : bodies[r]) {
        if (!engines[r].frozen(m)) {
          s.pose.p.x += s.linear.x / 60.0f;
          if (std::fabs(s.pose.p.x) > 29.0f) s.linear.x = -s.linear.x;
        }
        owned.emplace_back(m, s);
      }
      engines[r].tick(now, owned);
      apply_events(r);
      // The border ghosts tell the neighbours who owns what is near them (lossy too).
      std::uniform_real_distribution<double> u(0, 1);
      for (const auto& [m, s] : owned) {
        for (auto o : map.near(r, s.pose.p)) {
          if (u(rng) >= loss && !down[o]) engines[o].note_owner(m, r);
        }
      }
    }
    std::vector<InFlight> due;
    std::erase_if(bus, [&](const InFlight& f) {
      if (f.due > tick_no) return false;
      due.push_back(f);
      return true;
    });
    for (const auto& f : due) {
      if (f.m.to < 3 && down[f.m.to]) continue;
      engines[f.m.to].receive(now, f.m);
      apply_events(f.m.to);
    }
  }
  // "" when every model has at most one owner, and none only while released in transit.
  std::string ownership_error(std::uint32_t models) const {
    for (std::uint32_t m = 0; m < models; ++m) {
      int owners = 0, transit = 0;
      for (const auto& e : engines) {
        owners += e.owns(m);
        transit += e.in_transit(m);
      }
      if (owners > 1)
        return "model " + std::to_string(m) + " has " + std::to_string(owners) + " owners";
      if (owners == 0 && transit == 0) return "model " + std::to_string(m) + " has no owner";
    }
    return {};
  }
};

std::vector<BodyState> crossing_bodies(int n) {
  std::vector<BodyState> start;
  for (int i = 0; i < n; ++i) {
    start.push_back(at(-28.0f + 56.0f * static_cast<float>(i) / static_cast<float>(n),
                       (i % 2 ? 1.0f : -1.0f) * (3.0f + static_cast<float>(i % 5))));
  }
  return start;
}

TEST(RegionHandoff, OneOwnerEveryTickWhileBodiesCrossOverALossyRepeatingBus) {
  constexpr int kModels = 24;
  Cluster c(crossing_bodies(kModels));
  c.loss = 0.2;
  c.repeat = 0.2;
  for (int t = 0; t < 60 * 20; ++t) {
    c.step();
    const std::string error = c.ownership_error(kModels);
    ASSERT_EQ(error, "") << "tick " << c.tick_no;
  }
  // A quiet bus: everything in flight lands, every model is owned exactly once, in its box.
  c.loss = c.repeat = 0;
  for (auto& b : c.bodies)
    for (auto& [m, s] : b) s.linear = Vec3(0);
  for (int t = 0; t < 60 * 2; ++t) c.step();
  std::uint64_t in = 0, out = 0;
  for (std::uint32_t r = 0; r < 3; ++r) {
    in += c.engines[r].counters().in;
    out += c.engines[r].counters().out;
    EXPECT_EQ(c.engines[r].owned_count(), c.bodies[r].size());
    for (const auto& [m, s] : c.bodies[r]) {
      EXPECT_TRUE(c.engines[r].owns(m));
      EXPECT_EQ(c.map.owner_of(s.pose.p), r) << "model " << m;
    }
    EXPECT_EQ(c.engines[r].counters().refused, 0u);
  }
  std::size_t held = 0;
  for (const auto& b : c.bodies) held += b.size();
  EXPECT_EQ(held, static_cast<std::size_t>(kModels));
  EXPECT_GT(in, 50u);  // 24 bodies at 3..7 m/s over 58 m for 20 s cross about 80 times
  EXPECT_EQ(in, out);
  EXPECT_EQ(c.continuity_errors, 0u);
  std::printf("handoffs over 20 s with 20%% loss and 20%% repeats: %llu\n",
              static_cast<unsigned long long>(in));
}

TEST(RegionHandoff, ABodyWaitsAtTheBorderWhileTheNeighbourIsDownThenGoes) {
  Cluster c({at(8.0f, 2.0f)});  // centre region, heading east
  c.down[2] = true;
  for (int t = 0; t < 60 * 4; ++t) {
    c.step();
    ASSERT_EQ(c.ownership_error(1), "");
  }
  EXPECT_TRUE(c.engines[1].owns(0));
  EXPECT_TRUE(c.engines[1].frozen(0));
  const BodyState waiting = c.bodies[1].at(0);
  // Offered on the first tick past x = 10, it went on for hold_after, then stopped there.
  const double hold = HandoffConfig{}.hold_after;
  EXPECT_GE(waiting.pose.p.x, 10.0f + 2.0 * hold - 1e-4);
  EXPECT_LT(waiting.pose.p.x, 10.0f + 2.0 * (hold + 2.0 / 60.0) + 1e-4);
  EXPECT_EQ(c.engines[1].counters().failed, 1u);  // counted (and logged) once
  c.down[2] = false;
  for (int t = 0; t < 60; ++t) c.step();
  EXPECT_TRUE(c.engines[2].owns(0));
  EXPECT_FALSE(c.engines[1].owns(0));
  EXPECT_EQ(c.bodies[2].at(0).linear.x, 2.0f);  // it keeps its velocity
  EXPECT_GT(c.bodies[2].at(0).pose.p.x, waiting.pose.p.x);
  EXPECT_EQ(c.continuity_errors, 0u);
}

TEST(RegionHandoff, HostileOrConfusedPeerMessagesAreRefusedAndChangeNothing) {
  const RegionMap map = three_in_a_row();
  // Model 0 is west's, model 1 centre's.
  const std::vector<std::uint32_t> owners = {0, 1};
  HandoffEngine west(map, 0, owners), centre(map, 1, owners);
  BodyState inside_centre = at(0.0f, 0.0f), nan_state = at(0.0f, 0.0f);
  nan_state.linear.y = std::nanf("");
  BodyState not_unit = inside_centre;
  not_unit.pose.q = vw::Quat{2, 0, 0, 0};
  struct Case {
    const char* what;
    HandoffMessage m;
  } cases[] = {
      {"an offer from a region that does not own the model",
       {HandoffKind::Offer, 7, 2, 1, 0, inside_centre, {}}},
      {"an offer of a model the receiver owns",
       {HandoffKind::Offer, 8, 0, 1, 1, inside_centre, {}}},
      {"an offer with a centre outside the receiver",
       {HandoffKind::Offer, 9, 0, 1, 0, at(20, 0), {}}},
      {"a non-finite state", {HandoffKind::Offer, 10, 0, 1, 0, nan_state, {}}},
      {"a rotation that is not unit", {HandoffKind::Offer, 11, 0, 1, 0, not_unit, {}}},
      {"a model the world does not have", {HandoffKind::Offer, 12, 0, 1, 99, inside_centre, {}}},
      {"a message for another region", {HandoffKind::Offer, 13, 0, 2, 0, inside_centre, {}}},
      {"a sender outside the map", {HandoffKind::Offer, 14, 9, 1, 0, inside_centre, {}}},
      {"a sender claiming to be the receiver",
       {HandoffKind::Offer, 15, 1, 1, 0, inside_centre, {}}},
      {"a Release never accepted", {HandoffKind::Release, 16, 0, 1, 0, inside_centre, {}}},
      {"a Done for no handoff", {HandoffKind::Done, 17, 0, 1, 1, inside_centre, {}}},
      {"an Accept for no offer", {HandoffKind::Accept, 18, 0, 1, 1, {}, {}}},
  };
  std::uint64_t refused = 0;
  for (const auto& c : cases) {
    centre.receive(1.0, c.m);
    EXPECT_EQ(centre.counters().refused, ++refused) << c.what;
    const HandoffEvents e = centre.take_events();
    EXPECT_TRUE(e.adopted.empty() && e.released.empty()) << c.what;
    EXPECT_FALSE(centre.owns(0)) << c.what;
    EXPECT_TRUE(centre.owns(1)) << c.what;
  }
  // The refusals go back to senders that are regions of the map, never to the receiver itself.
  for (const auto& m : centre.take_outbox()) {
    EXPECT_EQ(m.kind, HandoffKind::Refuse);
    EXPECT_NE(m.to, 1u);
    EXPECT_LT(m.to, 3u);
  }
  // A refused offer is taken back by its sender: the model stays owned, nothing vanishes.
  const std::pair<std::uint32_t, BodyState> moved[] = {{0, inside_centre}};
  west.tick(2.0, moved);
  auto offer = west.take_outbox();
  ASSERT_EQ(offer.size(), 1u);
  EXPECT_FALSE(west.frozen(0));  // simulated on while the neighbour answers
  west.tick(2.3, moved);         // unanswered for hold_after (0.25 s): held where it is
  EXPECT_TRUE(west.frozen(0));
  EXPECT_EQ(west.take_events().frozen, std::vector<std::uint32_t>{0});
  (void)west.take_outbox();  // the Offer again
  west.receive(2.35, {HandoffKind::Refuse, offer[0].id, 1, 0, 0, {}, "test"});
  EXPECT_TRUE(west.owns(0));
  EXPECT_FALSE(west.frozen(0));
  EXPECT_EQ(west.take_events().thawed, std::vector<std::uint32_t>{0});
  // Not offered again before refused_wait (1 s), then offered again.
  west.tick(2.5, moved);
  EXPECT_TRUE(west.take_outbox().empty());
  west.tick(3.4, moved);
  EXPECT_EQ(west.take_outbox().size(), 1u);
}

TEST(RegionHandoff, EveryMessageRepeatedGetsTheSameAnswerAndAdoptsOnce) {
  const RegionMap map = three_in_a_row();
  const std::vector<std::uint32_t> owners = {0};
  HandoffEngine west(map, 0, owners), centre(map, 1, owners);
  const std::pair<std::uint32_t, BodyState> moved[] = {{0, at(-9.9f, 1.0f)}};
  west.tick(1.0, moved);
  const auto offer = west.take_outbox().at(0);
  centre.receive(1.0, offer);
  centre.receive(1.0, offer);
  auto accepts = centre.take_outbox();
  ASSERT_EQ(accepts.size(), 2u);
  EXPECT_EQ(accepts[0].kind, HandoffKind::Accept);
  EXPECT_EQ(accepts[1].kind, HandoffKind::Accept);
  west.receive(1.1, accepts[0]);
  west.receive(1.1, accepts[1]);
  auto releases = west.take_outbox();
  ASSERT_EQ(releases.size(), 2u);
  EXPECT_EQ(west.take_events().released.size(), 1u);
  centre.receive(1.2, releases[0]);
  centre.receive(1.2, releases[1]);
  centre.receive(1.2, offer);  // a very late repeat of the offer
  const auto adopted = centre.take_events().adopted;
  ASSERT_EQ(adopted.size(), 1u);
  EXPECT_EQ(adopted[0].second.pose.p, moved[0].second.pose.p);
  auto dones = centre.take_outbox();
  ASSERT_EQ(dones.size(), 3u);
  for (const auto& d : dones) EXPECT_EQ(d.kind, HandoffKind::Done);
  for (const auto& d : dones) west.receive(1.3, d);
  EXPECT_EQ(west.counters().out, 1u);
  EXPECT_EQ(centre.counters().in, 1u);
  EXPECT_EQ(west.counters().refused + centre.counters().refused, 0u);
  EXPECT_TRUE(centre.owns(0));
  EXPECT_FALSE(west.owns(0));
  EXPECT_EQ(west.pending(), 0u);
}

}  // namespace
