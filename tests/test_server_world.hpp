#pragma once
// The small world the server and client tests share: a floor, a wall across x = 1, a ball above
// the floor, two spawn points west of the wall; and a server on it, on ephemeral loopback ports.
#include <memory>
#include <string>

#include <gtest/gtest.h>
#include <spdlog/spdlog.h>

#include "vw/geometry/primitives.hpp"
#include "vw/server/server.hpp"
#include "vw/world/scenes.hpp"
#include "vw/world/world.hpp"

namespace vwtest {

inline vw::scenes::SceneInfo build_wall_and_ball(vw::World& world, float ball_height,
                                                 std::string name) {
  using namespace vw;
  auto floor_mesh = world.add_mesh("floor", *primitives::box({5, 0.25f, 5}));
  auto wall_mesh = world.add_mesh("wall", *primitives::box({0.1f, 1.5f, 5}));
  auto ball_mesh = world.add_mesh("ball", *primitives::ico_sphere(0.2f, 2));
  EXPECT_TRUE(world.add_model({"floor",
                               *floor_mesh,
                               ModelKind::Stationary,
                               Pose::translation({0, -0.25f, 0}),
                               {},
                               Vec3(0),
                               Vec3(0)}));
  EXPECT_TRUE(world.add_model({"wall",
                               *wall_mesh,
                               ModelKind::Stationary,
                               Pose::translation({1, 1.5f, 0}),
                               {},
                               Vec3(0),
                               Vec3(0)}));
  EXPECT_TRUE(world.add_model({"ball",
                               *ball_mesh,
                               ModelKind::Dynamic,
                               Pose::translation({0, ball_height, -2}),
                               {},
                               Vec3(0),
                               Vec3(0)}));
  return {std::move(name),
          {{"a", Pose::translation({0, 1.7f, 0})}, {"b", Pose::translation({-1, 1.7f, 0})}}};
}

// The server on build_wall_and_ball (ball 6 m up), started on its own threads.
inline std::unique_ptr<vw::server::Server> start_server(vw::server::ServerConfig config = {},
                                                        vw::server::ServerOptions options = {
                                                            .handle_signals = false}) {
  auto world = std::make_unique<vw::World>();
  auto scene = build_wall_and_ball(*world, 6, "test");
  config.tcp_port = 0;
  config.udp_port = 0;
  config.stats_interval = 0;
  config.log_level = "warn";
  spdlog::set_level(spdlog::level::warn);
  auto s = vw::server::Server::create(config, std::move(world), scene, options);
  EXPECT_TRUE(s) << (s ? "" : s.error().message);
  if (!s) return nullptr;
  (*s)->start();
  return std::move(*s);
}

}  // namespace vwtest
