// The large world (scenes::build_large_world): rooms, bodies, spawn points, walls and doors, and
// the server's --scene flag that starts it.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <set>
#include <string>
#include <unordered_map>
#include <variant>
#include <vector>

#include <gtest/gtest.h>

#include "vw/server/config.hpp"
#include "vw/world/scenes.hpp"
#include "vw/world/world.hpp"

namespace {

using vw::ModelId;
using vw::ModelKind;
using vw::Vec3;
namespace scenes = vw::scenes;

struct Box {
  Vec3 lo{1e30f}, hi{-1e30f};
};

Box world_box(const vw::World& w, ModelId id) {
  const auto info = w.info(id);
  Box b;
  for (const Vec3& v : w.mesh(info->mesh)->vertices) {
    const Vec3 p = info->pose.apply(v);
    b.lo = glm::min(b.lo, p);
    b.hi = glm::max(b.hi, p);
  }
  return b;
}

bool boxes_overlap(const Box& a, const Box& b, float pad = 0) {
  for (int i = 0; i < 3; ++i) {
    if (std::min(a.hi[i], b.hi[i]) + pad <= std::max(a.lo[i], b.lo[i])) return false;
  }
  return true;
}

std::vector<ModelId> dynamic_bodies(const vw::World& w) {
  std::vector<ModelId> out;
  for (ModelId id : w.models()) {
    if (w.info(id)->kind == ModelKind::Dynamic) out.push_back(id);
  }
  return out;
}

// The room (ix, iz) whose inner square holds p, if any.
bool in_some_room(const scenes::LargeWorldDef& def, const Vec3& p, float margin) {
  for (int iz = 0; iz < def.rooms_z; ++iz) {
    for (int ix = 0; ix < def.rooms_x; ++ix) {
      const Vec3 c = scenes::large_room_centre(def, ix, iz);
      if (std::fabs(p.x - c.x) < scenes::kRoomHalf - margin &&
          std::fabs(p.z - c.z) < scenes::kRoomHalf - margin) {
        return true;
      }
    }
  }
  return false;
}

class ScenesLarge : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    world_ = new vw::World();
    auto info = scenes::build_large_world(*world_, def_);
    ASSERT_TRUE(info) << info.error().message;
    info_ = new scenes::SceneInfo(std::move(*info));
    world_->commit();
  }
  static void TearDownTestSuite() {
    delete world_;
    delete info_;
    world_ = nullptr;
    info_ = nullptr;
  }
  static inline scenes::LargeWorldDef def_{};
  static inline vw::World* world_ = nullptr;  // as built, never stepped
  static inline scenes::SceneInfo* info_ = nullptr;
};

TEST_F(ScenesLarge, HasFiveThousandBodiesWithUniqueNames) {
  EXPECT_EQ(info_->name, "large");
  std::set<std::string> names;
  int dynamic = 0, kinematic = 0;
  for (ModelId id : world_->models()) {
    const auto m = world_->info(id);
    EXPECT_TRUE(names.insert(std::string(m->name)).second) << "duplicate name " << m->name;
    dynamic += m->kind == ModelKind::Dynamic;
    kinematic += m->kind == ModelKind::Kinematic;
  }
  EXPECT_GE(dynamic, 5000);
  EXPECT_EQ(kinematic, def_.rooms_x * def_.rooms_z) << "one turntable per room";
  std::set<std::string> spawn_names;
  for (const auto& s : info_->spawns) {
    EXPECT_TRUE(spawn_names.insert(s.name).second) << "duplicate spawn " << s.name;
  }
}

TEST_F(ScenesLarge, BodiesDoNotOverlapAtStart) {
  // No two world boxes intersect (found through a 1 m grid over xz); and the pairs within 2 cm
  // of each other (the boxes of one stack, 1 mm apart) pass World::overlap, the exact test.
  const auto bodies = dynamic_bodies(*world_);
  std::vector<Box> boxes;
  boxes.reserve(bodies.size());
  std::unordered_map<std::int64_t, std::vector<std::size_t>> grid;
  auto key = [](int x, int z) { return (static_cast<std::int64_t>(x) << 32) ^ (z & 0xffffffff); };
  for (std::size_t i = 0; i < bodies.size(); ++i) {
    boxes.push_back(world_box(*world_, bodies[i]));
    const Box& b = boxes.back();
    for (int x = static_cast<int>(std::floor(b.lo.x)); x <= static_cast<int>(std::floor(b.hi.x));
         ++x) {
      for (int z = static_cast<int>(std::floor(b.lo.z)); z <= static_cast<int>(std::floor(b.hi.z));
           ++z) {
        grid[key(x, z)].push_back(i);
      }
    }
  }
  std::set<std::pair<std::size_t, std::size_t>> touching, close;
  for (const auto& [k, cell] : grid) {
    for (std::size_t a = 0; a < cell.size(); ++a) {
      for (std::size_t b = a + 1; b < cell.size(); ++b) {
        const auto pair = std::make_pair(std::min(cell[a], cell[b]), std::max(cell[a], cell[b]));
        if (boxes_overlap(boxes[cell[a]], boxes[cell[b]])) touching.insert(pair);
        if (boxes_overlap(boxes[cell[a]], boxes[cell[b]], 0.02f)) close.insert(pair);
      }
    }
  }
  EXPECT_GT(close.size(), 1000u) << "the stacks' neighbours are checked exactly";
  for (const auto& [a, b] : close) {
    auto o = world_->overlap(bodies[a], bodies[b]);
    ASSERT_TRUE(o) << o.error().message;
    EXPECT_FALSE(*o) << world_->info(bodies[a])->name << " overlaps "
                     << world_->info(bodies[b])->name;
  }
  EXPECT_TRUE(touching.empty()) << touching.size() << " pairs of bodies with touching boxes";
  // And all of them inside a room, on or above the floor.
  for (std::size_t i = 0; i < bodies.size(); ++i) {
    EXPECT_GE(boxes[i].lo.y, 0.0f) << world_->info(bodies[i])->name;
    EXPECT_TRUE(in_some_room(def_, 0.5f * (boxes[i].lo + boxes[i].hi), 0.2f))
        << world_->info(bodies[i])->name;
  }
}

TEST_F(ScenesLarge, SpawnPointsAreInRoomsAndClearOfBodies) {
  const int rooms = def_.rooms_x * def_.rooms_z;
  EXPECT_EQ(info_->spawns.size(), static_cast<std::size_t>(4 * rooms));
  std::vector<int> per_room(static_cast<std::size_t>(rooms), 0);
  const auto bodies = dynamic_bodies(*world_);
  for (const auto& s : info_->spawns) {
    EXPECT_NEAR(s.pose.p.y, scenes::kEyeHeight, 1e-5f) << s.name;
    for (int iz = 0; iz < def_.rooms_z; ++iz) {
      for (int ix = 0; ix < def_.rooms_x; ++ix) {
        const Vec3 c = scenes::large_room_centre(def_, ix, iz);
        if (std::fabs(s.pose.p.x - c.x) < scenes::kRoomHalf - 1.0f &&
            std::fabs(s.pose.p.z - c.z) < scenes::kRoomHalf - 1.0f) {
          ++per_room[static_cast<std::size_t>(iz * def_.rooms_x + ix)];
        }
      }
    }
    // Nothing within half a metre of the head (a head is a 0.12 m sphere).
    for (ModelId id : bodies) {
      const Box b = world_box(*world_, id);
      const Vec3 nearest = glm::clamp(s.pose.p, b.lo, b.hi);
      ASSERT_GT(glm::length(nearest - s.pose.p), 0.5f)
          << s.name << " is next to " << world_->info(id)->name;
    }
    // The eye looks at the room's centre: level, towards the turntable.
    const Vec3 fwd = s.pose.apply_direction({0, 0, -1});
    EXPECT_NEAR(fwd.y, 0.0f, 1e-5f) << s.name;
  }
  for (int n : per_room) EXPECT_EQ(n, 4) << "four spawn points in every room";
}

TEST_F(ScenesLarge, WallsBlockSightAndDoorsLetItThrough) {
  const Vec3 up{0, 2.0f, 0};  // above every stack (1.2 m), under the doors' lintels (2.2 m)
  const Vec3 c00 = scenes::large_room_centre(def_, 0, 0) + up;
  const Vec3 c10 = scenes::large_room_centre(def_, 1, 0) + up;
  const Vec3 c01 = scenes::large_room_centre(def_, 0, 1) + up;
  const Vec3 c11 = scenes::large_room_centre(def_, 1, 1) + up;
  // Through the door between (0,0) and (1,0), and between (0,0) and (0,1).
  EXPECT_TRUE(world_->line_of_sight(c00, c10));
  EXPECT_TRUE(world_->line_of_sight(c00, c01));
  // Beside the door: the wall.
  const Vec3 side{0, 0, 4.0f};
  EXPECT_FALSE(world_->line_of_sight(c00 + side, c10 + side));
  EXPECT_FALSE(world_->line_of_sight(c00 + Vec3(4.0f, 0, 0), c01 + Vec3(4.0f, 0, 0)));
  // Diagonally into the next room but one: walls all the way.
  EXPECT_FALSE(world_->line_of_sight(c00, c11));
  // Above the door, the lintel.
  EXPECT_FALSE(world_->line_of_sight(c00 + Vec3(0, 0.6f, 0), c10 + Vec3(0, 0.6f, 0)));
  // From a spawn point, most of the other rooms' centres are out of sight.
  int seen = 0, total = 0;
  const Vec3 eye = info_->spawns.front().pose.p;
  for (int iz = 0; iz < def_.rooms_z; ++iz) {
    for (int ix = 0; ix < def_.rooms_x; ++ix) {
      const Vec3 room = scenes::large_room_centre(def_, ix, iz);
      if (std::fabs(eye.x - room.x) < scenes::kRoomHalf &&
          std::fabs(eye.z - room.z) < scenes::kRoomHalf) {
        continue;  // its own room
      }
      const Vec3 c = room + Vec3(0.5f, 1.5f, 2.5f);
      ++total;
      seen += world_->line_of_sight(eye, c);
    }
  }
  EXPECT_LE(seen, total / 4) << seen << " of " << total << " other rooms in sight";
}

TEST(Scenes, LargeWorldSettlesAndTheTurntablesKeepSomeMoving) {
  vw::World world;
  auto info = scenes::build_large_world(world);
  ASSERT_TRUE(info) << info.error().message;
  const auto bodies = dynamic_bodies(world);
  for (int i = 0; i < 120; ++i) world.step(1.0f / 60);  // 2 s
  int asleep = 0, riders_awake = 0, riders = 0;
  for (ModelId id : bodies) {
    const auto m = world.info(id);
    asleep += m->sleeping;
    if (std::string(m->name).find("_rider_") != std::string::npos) {
      ++riders;
      riders_awake += !m->sleeping;
    }
    EXPECT_GT(world_box(world, id).lo.y, -0.02f) << m->name << " sank into the floor";
  }
  EXPECT_GE(asleep, static_cast<int>(bodies.size() * 95 / 100)) << "most bodies sleep";
  EXPECT_GT(riders, 0);
  EXPECT_EQ(riders_awake, riders) << "the turntables keep their riders moving";
  EXPECT_GT(world.moved().size(), static_cast<std::size_t>(riders)) << "riders and turntables";
}

TEST(Scenes, LargeWorldChecksItsArguments) {
  vw::World a;
  EXPECT_FALSE(scenes::build_large_world(a, {.rooms_x = 0}));
  vw::World b;
  EXPECT_FALSE(scenes::build_large_world(b, {.bodies = 1'000'000}));
  vw::World c;  // a small one: 2 x 1 rooms, 100 bodies
  auto info = scenes::build_large_world(c, {.rooms_x = 2, .rooms_z = 1, .bodies = 100});
  ASSERT_TRUE(info) << info.error().message;
  EXPECT_EQ(dynamic_bodies(c).size(), 100u);
  EXPECT_EQ(info->spawns.size(), 8u);
}

TEST(Scenes, ServerSceneFlagChoosesTheLargeWorld) {
  auto parse = [](std::vector<const char*> args) {
    args.insert(args.begin(), "vwserver");
    return vw::server::parse_command_line(static_cast<int>(args.size()), args.data());
  };
  auto def = parse({});
  ASSERT_TRUE(std::holds_alternative<vw::server::ServerConfig>(def));
  EXPECT_EQ(std::get<vw::server::ServerConfig>(def).scene, "default");
  auto large = parse({"--scene", "large"});
  ASSERT_TRUE(std::holds_alternative<vw::server::ServerConfig>(large));
  EXPECT_EQ(std::get<vw::server::ServerConfig>(large).scene, "large");
  auto bad = parse({"--scene", "huge"});
  ASSERT_TRUE(std::holds_alternative<vw::server::CommandLineExit>(bad));
  EXPECT_NE(std::get<vw::server::CommandLineExit>(bad).status, 0);
  EXPECT_NE(std::get<vw::server::CommandLineExit>(bad).message.find("--scene"), std::string::npos);
  // A world file and a scene together: refused, naming both.
  const auto file = std::filesystem::temp_directory_path() / "vw_test_scenes_world.json";
  std::ofstream(file) << "{}\n";
  auto both = parse({"--world", file.c_str(), "--scene", "large"});
  ASSERT_TRUE(std::holds_alternative<vw::server::CommandLineExit>(both));
  const auto& exit = std::get<vw::server::CommandLineExit>(both);
  EXPECT_EQ(exit.status, 2);
  EXPECT_NE(exit.message.find("--world"), std::string::npos) << exit.message;
  EXPECT_NE(exit.message.find("--scene"), std::string::npos) << exit.message;
  std::filesystem::remove(file);
}

}  // namespace
