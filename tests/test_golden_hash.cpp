// Golden hashes: the state hash of fixed scenes after a fixed number of steps, stored here, so
// that any change that alters the simulation is seen (and the stored value updated on purpose).
#include <cinttypes>
#include <cstdint>
#include <cstdio>
#include <optional>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "vw/server/workers.hpp"
#include "vw/world/scenes.hpp"
#include "vw/world/world.hpp"

namespace {

// ---- THE STORED VALUES ------------------------------------------------------------------------
// A change to the step, the scenes or the float flags changes these. When that is intended,
// replace them with the values the failing test prints (and say so in the commit message).
constexpr std::uint64_t kDefaultWorldHash = 0xb7dff361b8a10064ull;
constexpr std::uint64_t kLargeWorldHash = 0xfc326494d8d7c52cull;
// -----------------------------------------------------------------------------------------------

constexpr int kSteps = 300;  // 5 s at 60 Hz
constexpr float kDt = 1.0f / 60.0f;

std::string hex(std::uint64_t h) {
  char buf[24];
  std::snprintf(buf, sizeof buf, "0x%016" PRIx64, h);
  return buf;
}

std::string update_note(const char* constant, std::uint64_t got) {
  return std::string("the simulation changed: ") + constant + " is now " + hex(got) +
         "ull. If the change is intended, update " + constant +
         " in tests/test_golden_hash.cpp on purpose (and say so in the commit message).";
}

// Throws the first dynamic bodies (deterministically), so that the run has flight, impacts,
// bounces, friction, stacking and sleep, not only bodies at rest.
void throw_some(vw::World& w, int count) {
  int thrown = 0;
  for (vw::ModelId id : w.models()) {
    if (thrown >= count) break;
    if (w.info(id)->kind != vw::ModelKind::Dynamic) continue;
    const float k = static_cast<float>(thrown);
    ASSERT_TRUE(w.set_velocity(id, {2.0f - 0.4f * k, 2.5f + 0.1f * k, 0.8f - 0.2f * k},
                               {0.5f * k, 3.0f, -1.0f})
                    .has_value());
    ++thrown;
  }
}

enum class Scene { Default, Large, Pile };

// The hash after kSteps; per-step hashes go to `hashes` when given.
std::uint64_t run(Scene scene, int threads, std::vector<std::uint64_t>* hashes = nullptr) {
  vw::WorldDef def;
  def.threads = threads;
  vw::World w(def);
  // More than one thread: the step's parallel phases run on the server's pool (as in vwserver).
  std::optional<vw::server::WorkerPool> pool;
  if (threads > 1) {
    pool.emplace(static_cast<std::size_t>(threads));
    w.set_jobs(&*pool);
  }
  if (scene == Scene::Pile) {
    EXPECT_TRUE(vw::scenes::build_pile(w, 1000, 7).has_value());
  } else if (scene == Scene::Default) {
    EXPECT_TRUE(vw::scenes::build_default_world(w).has_value());
    throw_some(w, 8);
  } else {
    vw::scenes::LargeWorldDef large;  // 2 x 2 rooms with turntables and throws: cheap but busy
    large.rooms_x = 2;
    large.rooms_z = 2;
    large.bodies = 1000;
    EXPECT_TRUE(vw::scenes::build_large_world(w, large).has_value());
    throw_some(w, 40);
  }
  for (int i = 0; i < kSteps; ++i) {
    w.step(kDt);
    if (hashes) hashes->push_back(w.state_hash());
  }
  EXPECT_EQ(w.tick(), static_cast<std::uint64_t>(kSteps));
  return w.state_hash();
}

}  // namespace

TEST(GoldenHash, DefaultWorldAfter300Steps) {
  const std::uint64_t got = run(Scene::Default, 1);
  EXPECT_EQ(got, kDefaultWorldHash) << update_note("kDefaultWorldHash", got);
}

TEST(GoldenHash, LargeWorldAfter300Steps) {
  const std::uint64_t got = run(Scene::Large, 1);
  EXPECT_EQ(got, kLargeWorldHash) << update_note("kLargeWorldHash", got);
}

// The step's (the server's WorkerPool) and Embree's threads must not change the result:
// identical at every step, in the default world, the large world and a 1,000-body pile.
TEST(GoldenHash, OneAndTwoThreadsAgreeAtEveryStep) {
  for (Scene scene : {Scene::Default, Scene::Large, Scene::Pile}) {
    SCOPED_TRACE(scene == Scene::Default ? "default world"
                 : scene == Scene::Large ? "large world"
                                         : "1,000-body pile");
    std::vector<std::uint64_t> one, two;
    run(scene, 1, &one);
    run(scene, 2, &two);
    ASSERT_EQ(one.size(), two.size());
    for (std::size_t i = 0; i < one.size(); ++i) {
      ASSERT_EQ(one[i], two[i]) << "step " << i + 1 << ": " << hex(one[i]) << " with 1 thread, "
                                << hex(two[i]) << " with 2";
    }
  }
}
