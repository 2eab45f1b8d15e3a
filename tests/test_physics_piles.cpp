// Big piles (scenes::build_pile): as the upper layers land nothing is pushed below the floor or
// out of the room. Bounded in time: only until the upper layers have landed.
#include <cmath>
#include <string>

#include <gtest/gtest.h>

#include "vw/world/scenes.hpp"
#include "vw/world/world.hpp"

namespace {

using namespace vw;

// The lowest a pile body may be: its centre half a body (0.2 m) above the floor top (y = 0),
// less a generous penetration allowance; and inside the room's walls.
void expect_inside_room(const World& w, int step, int& checked) {
  for (ModelId id : w.models()) {
    const auto i = *w.info(id);
    if (i.kind != ModelKind::Dynamic) continue;
    ++checked;
    ASSERT_GT(i.pose.p.y, 0.1f) << i.name << " below the floor at step " << step;
    ASSERT_LT(std::fabs(i.pose.p.x), scenes::kRoomHalf) << i.name << " out of the room";
    ASSERT_LT(std::fabs(i.pose.p.z), scenes::kRoomHalf) << i.name << " out of the room";
  }
}

// Until the top layer has landed: it starts 0.5 m a layer up, so sqrt(2 h / g) plus a margin.
void run_pile(int bodies, int steps) {
  World w;
  ASSERT_TRUE(scenes::build_pile(w, bodies, 7).has_value());
  int checked = 0;
  for (int i = 0; i < steps; ++i) {
    w.step(1.0f / 60.0f);
    if (i % 10 == 9) expect_inside_room(w, i, checked);
  }
  expect_inside_room(w, steps, checked);
  EXPECT_GT(checked, bodies);
}

TEST(PhysicsPiles, ThousandBodiesStayAboveTheFloor) {
  run_pile(1000, 150);
}

TEST(PhysicsPiles, TwoThousandBodiesStayAboveTheFloor) {
  run_pile(2000, 100);
}

// 20 layers: the top one lands after about 90 steps; the lower layers are struck until ~150.
TEST(PhysicsPiles, FiveThousandBodiesStayAboveTheFloor) {
  run_pile(5000, 150);
}

}  // namespace
