// Time dilation: the factor follows the tick's cost, and a server twice overloaded slows its
// world, tells its clients, and drops no one.
#include <gtest/gtest.h>

#include <chrono>

#include "server_harness.hpp"
#include "test_server_world.hpp"
#include "vw/server/dilation.hpp"
#include "vw/server/server.hpp"

namespace {

using namespace std::chrono_literals;
using vw::server::DilationConfig;
using vw::server::TimeDilation;

TEST(TimeDilation, FactorFitsTheTickCostAndRecoversGradually) {
  const double period = 1.0 / 60;
  TimeDilation d;
  for (int i = 0; i < 10; ++i) EXPECT_EQ(d.observe(0.5 * period, period), 1.0);
  // One late pump (a spike) is caught up with steps, not dilated.
  EXPECT_EQ(d.observe(5 * period, period), 1.0);
  // Twice the period per step: the world runs at target_load / 2.
  for (int i = 0; i < 200; ++i) d.observe(2 * period, period);
  EXPECT_NEAR(d.factor(), 0.45, 0.01);
  EXPECT_NEAR(d.dilated_period(period), period / d.factor(), 1e-12);
  // Ten times: clamped at min_factor.
  for (int i = 0; i < 60; ++i) d.observe(100 * period, period);
  EXPECT_EQ(d.factor(), DilationConfig{}.min_factor);
  // Cheap again: it rises by at most `recover` per pump, then sits at 1.
  const double before = d.factor();
  d.observe(0.1 * period, period);
  EXPECT_LE(d.factor(), before + DilationConfig{}.recover + 1e-12);
  for (int i = 0; i < 400; ++i) d.observe(0.1 * period, period);
  EXPECT_EQ(d.factor(), 1.0);

  TimeDilation off({.enabled = false});
  EXPECT_EQ(off.observe(10 * period, period), 1.0);
}

TEST(TimeDilation, TwiceOverloadedTheWorldSlowsAndNoOneIsDropped) {
  auto world = std::make_unique<vw::World>();
  auto scene = vwtest::build_wall_and_ball(*world, 6, "test");
  vw::server::ServerConfig config;
  config.tcp_port = 0;
  config.udp_port = 0;
  config.stats_interval = 0;
  config.log_level = "warn";
  config.tick_rate = 30;
  // Each tick costs twice its period.
  const vw::server::ServerOptions options{.handle_signals = false,
                                          .extra_tick_seconds = 2.0 / config.tick_rate};
  auto s = vw::server::Server::create(config, std::move(world), scene, options);
  ASSERT_TRUE(s) << s.error().message;
  auto& server = *s;
  server->start();
  vwtest::TestClient c(server->tcp_port());
  ASSERT_TRUE(c.connected());
  ASSERT_TRUE(c.join("patient", false, 10000ms));
  const auto steps0 = server->stats().steps;
  const auto t0 = std::chrono::steady_clock::now();
  c.poll(3000ms);
  const double wall = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  const auto stats = server->stats();
  // The world ran slower than real time (at most 70% of 30 steps a second), at the factor the
  // server reports, and the client is still in.
  EXPECT_LT(stats.time_dilation, 0.6);
  EXPECT_GE(stats.time_dilation, DilationConfig{}.min_factor);
  EXPECT_LT(static_cast<double>(stats.steps - steps0), 0.7 * config.tick_rate * wall);
  EXPECT_GT(stats.steps, steps0);
  EXPECT_FALSE(c.closed());
  EXPECT_EQ(stats.clients, 1u);
  // Snapshots tell the factor.
  EXPECT_GT(c.datagram_snapshots(), 0u);
  EXPECT_LT(c.last_time_dilation(), 0.7f);
}

}  // namespace
