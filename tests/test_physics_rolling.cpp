// Rolling resistance (Material::rolling_resistance) against the analytic slowdown of a ball
// rolling without slipping: the contact's torque c r N = c r m g takes the kinetic energy
// 7/10 m v^2 at the rate c r m g w = c m g v, so a = 5/7 c g, and the ball stops after
// v0^2 / (2 a). Without it a ball rolls on.
#include <cmath>
#include <filesystem>
#include <fstream>
#include <string>

#include <gtest/gtest.h>

#include "physics_helpers.hpp"
#include "vw/world/world_file.hpp"

namespace {

using namespace vw;
using namespace vw::physics_test;

constexpr float kRadius = 0.2f;
constexpr float kG = 9.81f;

struct Rolled {
  float distance = 0;  // m along x when the speed first fell below kSlow
  float time = -1;     // s, or -1 if it never did
  float speed_after_1s = 0;
};
constexpr float kSlow = 0.1f;  // m/s: above the sleep threshold, so the ball is still awake

Rolled roll(float coefficient, float v0, float rate, int max_steps) {
  World w;
  add_slab(w, "floor", {20, 0.5f, 20}, {0, -0.5f, 0});
  ModelDef d;
  d.name = "ball";
  d.mesh = ball_mesh(w, kRadius);
  d.kind = ModelKind::Dynamic;
  d.pose = Pose::translation({-10, kRadius, 0});
  d.material.restitution = 0;
  d.material.friction = 0.6f;
  d.material.rolling_resistance = coefficient;
  d.linear_velocity = {v0, 0, 0};
  d.angular_velocity = {0, 0, -v0 / kRadius};  // rolling without slipping along +x
  auto id = w.add_model(d);
  EXPECT_TRUE(id.has_value()) << (id ? "" : id.error().message);
  Rolled out;
  const float dt = 1.0f / rate;
  for (int i = 1; i <= max_steps; ++i) {
    w.step(dt);
    const ModelInfo info = *w.info(*id);
    const float speed = glm::length(info.linear_velocity);
    if (i == static_cast<int>(rate)) out.speed_after_1s = speed;
    if (speed < kSlow && out.time < 0) {
      out.time = static_cast<float>(i) * dt;
      out.distance = info.pose.p.x + 10;
    }
  }
  return out;
}

TEST(PhysicsRolling, BallSlowsAtFiveSeventhsOfTheResistanceTimesG) {
  for (float coefficient : {0.05f, 0.1f, 0.2f}) {
    for (float v0 : {1.0f, 2.5f}) {
      for (float rate : {30.0f, 60.0f}) {
        SCOPED_TRACE("c " + std::to_string(coefficient) + ", v0 " + std::to_string(v0) + " m/s, " +
                     std::to_string(rate) + " Hz");
        const float a = 5.0f / 7.0f * coefficient * kG;
        const float t_expected = (v0 - kSlow) / a;
        const float d_expected = (v0 * v0 - kSlow * kSlow) / (2 * a);
        const Rolled r = roll(coefficient, v0, rate, static_cast<int>((t_expected + 1) * rate));
        ASSERT_GT(r.time, 0) << "the ball never slowed below " << kSlow << " m/s";
        EXPECT_NEAR(r.time, t_expected, 0.03f * t_expected + 1.5f / rate);
        EXPECT_NEAR(r.distance, d_expected, 0.03f * d_expected + 0.01f);
      }
    }
  }
}

TEST(PhysicsRolling, WithoutResistanceABallRollsOn) {
  const Rolled r = roll(0.0f, 1.0f, 60.0f, 60);
  EXPECT_LT(r.time, 0);
  EXPECT_GT(r.speed_after_1s, 0.99f);
}

TEST(PhysicsRolling, NegativeResistanceIsRefused) {
  World w;
  ModelDef d;
  d.name = "ball";
  d.mesh = ball_mesh(w, kRadius);
  d.material.rolling_resistance = -0.1f;
  const auto id = w.add_model(d);
  ASSERT_FALSE(id.has_value());
  EXPECT_NE(id.error().message.find("rolling_resistance"), std::string::npos) << id.error().message;
}

// A world file's material sets it (for a model and a glTF node's extras alike, one reader);
// out of range is an error that names the field.
TEST(PhysicsRolling, WorldFileMaterialSetsIt) {
  const auto dir =
      std::filesystem::path(::testing::TempDir()) /
      ("vw_rolling_" + std::to_string(::testing::UnitTest::GetInstance()->random_seed()));
  std::filesystem::create_directories(dir);
  auto world_with = [&](const std::string& name, const std::string& material) {
    const std::string path = (dir / name).string();
    std::ofstream(path) << R"({"meshes": {"ball": {"primitive": "ico_sphere", "radius": 0.2}},
      "models": [{"name": "ball", "mesh": "ball", "kind": "dynamic", "material": )"
                        << material << "}]}";
    return path;
  };
  auto file = read_world_file(world_with("ok.json", R"({"rolling_resistance": 0.25})"));
  ASSERT_TRUE(file.has_value()) << file.error().message;
  World w;
  ASSERT_TRUE(add_world_file(w, *file).has_value());
  EXPECT_FLOAT_EQ(w.info(*w.find("ball"))->material.rolling_resistance, 0.25f);
  const auto bad = read_world_file(world_with("bad.json", R"({"rolling_resistance": 2})"));
  ASSERT_FALSE(bad.has_value());
  EXPECT_NE(bad.error().message.find("rolling_resistance"), std::string::npos)
      << bad.error().message;
  std::filesystem::remove_all(dir);
}

}  // namespace
