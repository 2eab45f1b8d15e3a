// RTT and clock offset from Ping/Pong, rate limits, and the network simulator itself.
#include <cstdint>
#include <vector>

#include <gtest/gtest.h>

#include "netsim.hpp"
#include "vw/net/connection.hpp"

namespace {

using namespace vw::net;

TEST(ProtocolConnection, ClockSampleMath) {
  // Server clock 1'000'000 us ahead; 30 us out, 50 us back.
  const std::uint64_t t0 = 5000, ts = 1'005'030, t1 = 5080;
  const auto s = clock_sample(t0, ts, t1);
  ASSERT_TRUE(s);
  EXPECT_DOUBLE_EQ(s->rtt_us, 80.0);
  EXPECT_DOUBLE_EQ(s->offset_us, 1'005'030.0 - 5040.0);  // asymmetry shows up as 10 us of error
  EXPECT_FALSE(clock_sample(100, 0, 99));
  const std::uint64_t big = ~std::uint64_t{0} - 10;  // no overflow in (t0 + t1)
  const auto b = clock_sample(big - 4, big, big);
  ASSERT_TRUE(b);
  EXPECT_DOUBLE_EQ(b->rtt_us, 4.0);
}

TEST(ProtocolConnection, ClockSampleTakesTheServersHoldOut) {
  // Server clock 1'000'000 us ahead; 40 us each way; the Ping waited 12'000 us in the server
  // (a tick's pump) before the Pong was stamped: arrival at 1'005'040, Pong at 1'017'040.
  const std::uint64_t t0 = 5000, ts = 1'017'040, t1 = 17'080, hold = 12'000;
  const auto s = clock_sample(t0, ts, t1, hold);
  ASSERT_TRUE(s);
  EXPECT_DOUBLE_EQ(s->rtt_us, 80.0);
  EXPECT_DOUBLE_EQ(s->offset_us, 1'000'000.0);  // exact: the hold no longer biases it
  // Without the hold the same exchange is 12 ms of rtt and 6 ms of clock error.
  const auto naive = clock_sample(t0, ts, t1);
  EXPECT_DOUBLE_EQ(naive->rtt_us, 12'080.0);
  EXPECT_DOUBLE_EQ(naive->offset_us - 1'000'000.0, 6000.0);
  // A hold longer than the round trip is clamped to it.
  EXPECT_DOUBLE_EQ(clock_sample(t0, ts, t1, 1'000'000)->rtt_us, 0.0);
}

TEST(ProtocolConnection, RttEstimatorConvergesAndIgnoresOutliers) {
  RttEstimator est;
  EXPECT_FALSE(est.has_sample());
  const std::int64_t offset = 2'000'000;  // server ahead by 2 s
  std::uint64_t now = 10'000'000;
  for (int i = 0; i < 400; ++i) {
    now += 100'000;
    const std::uint64_t t0 = now;
    const std::uint64_t out = 20'000 + (i % 7) * 500;  // symmetric-ish paths, 40 ms rtt
    const std::uint64_t back = 20'000 + (i % 5) * 500 + (i % 50 == 0 ? 200'000 : 0);
    const std::uint64_t ts = t0 + out + static_cast<std::uint64_t>(offset);
    const std::uint64_t t1 = t0 + out + back;
    EXPECT_TRUE(est.add(t0, ts, t1));
  }
  EXPECT_NEAR(est.rtt_us(), 42'000.0, 8'000.0);
  EXPECT_NEAR(est.offset_us(), double(offset), 2'000.0);
  EXPECT_NEAR(double(est.server_time(1'000'000)), 1'000'000.0 + double(offset), 2'000.0);
  EXPECT_NEAR(double(est.client_time(est.server_time(123'456'789))), 123'456'789.0, 1.0);
  EXPECT_FALSE(est.add(10, 0, 5));
  EXPECT_EQ(est.samples(), 400u);
}

TEST(ProtocolConnection, RateLimiterAllowsTheRateAndABurst) {
  RateLimiter lim(120.0, 4.0);
  std::uint64_t now = 1'000'000;
  int allowed = 0;
  for (int i = 0; i < 10; ++i) allowed += lim.allow(now);  // a burst at one instant
  EXPECT_EQ(allowed, 4);
  allowed = 0;
  for (int i = 0; i < 1000 * 10; ++i) {  // 1000 Hz for 10 s
    now += 1000;
    allowed += lim.allow(now);
  }
  EXPECT_NEAR(allowed, 1200, 5);
  EXPECT_GT(lim.refused(), 8000u);
  EXPECT_FALSE(lim.allow(now - 500'000));  // time going backwards earns nothing
}

TEST(ProtocolConnection, NetSimIsDeterministicAndDoesWhatItSays) {
  auto run = [](std::uint64_t seed) {
    vwtest::NetSim sim({.latency_us = 10'000,
                        .jitter_us = 5'000,
                        .loss = 0.25,
                        .duplicate = 0.1,
                        .reorder = 0.1,
                        .reorder_delay_us = 20'000,
                        .seed = seed});
    std::vector<std::vector<std::uint8_t>> got;
    for (std::uint64_t t = 0; t < 2000; ++t) {
      sim.send({static_cast<std::uint8_t>(t), static_cast<std::uint8_t>(t >> 8)}, t * 1000);
      for (auto& p : sim.receive(t * 1000)) got.push_back(p);
    }
    for (auto& p : sim.receive(~std::uint64_t{0})) got.push_back(p);
    return std::pair(got, sim.stats());
  };
  const auto [a, sa] = run(7);
  const auto [b, sb] = run(7);
  const auto [c, sc] = run(8);
  EXPECT_EQ(a, b);
  EXPECT_NE(a, c);
  EXPECT_NEAR(double(sa.lost) / 2000.0, 0.25, 0.04);
  EXPECT_NEAR(double(sa.duplicated) / double(sa.sent - sa.lost), 0.1, 0.03);
  EXPECT_EQ(sa.delivered, sa.sent - sa.lost + sa.duplicated);
  std::size_t out_of_order = 0;
  for (std::size_t i = 1; i < a.size(); ++i) {
    const int prev = a[i - 1][0] | (a[i - 1][1] << 8), cur = a[i][0] | (a[i][1] << 8);
    out_of_order += cur < prev;
  }
  EXPECT_GT(out_of_order, 50u);
  // No loss, no jitter: everything arrives exactly latency later, in order.
  vwtest::NetSim clean({.latency_us = 500});
  clean.send({1}, 0);
  clean.send({2}, 0);
  EXPECT_TRUE(clean.receive(499).empty());
  const auto got = clean.receive(500);
  ASSERT_EQ(got.size(), 2u);
  EXPECT_EQ(got[0][0], 1);
}

}  // namespace
