#pragma once
// Scene builders, in one place for the default world, tests, benchmarks and bots (Box2D's
// shared/benchmarks.c). Each builder adds to an empty World and is deterministic: the same
// arguments give the same models, names and poses on every machine.

#include <cstdint>
#include <string>
#include <vector>

#include "vw/geometry/mesh.hpp"
#include "vw/geometry/pose.hpp"
#include "vw/geometry/types.hpp"
#include "vw/world/world.hpp"

namespace vw::scenes {

// Where an avatar may appear: pose of the head (eye looking down -z of the pose).
struct SpawnPoint {
  std::string name;
  Pose pose;
};

struct SceneInfo {
  std::string name;
  std::vector<SpawnPoint> spawns;
};

// The room of the default world and the pile: floor top at y = 0, walls inside |x|, |z| <= 6.
inline constexpr float kRoomHalf = 6.0f;         // inner half-width of the room, m
inline constexpr float kWallHeight = 3.0f;       // m (the pile raises its walls above its grid)
inline constexpr float kEyeHeight = 1.7f;        // spawn points: head height above the floor, m
inline constexpr float kStackBoxHalf = 0.25f;    // build_stack: half extent of each box, m
inline constexpr float kPusherCubeHalf = 0.25f;  // build_pusher_grid: half extent of a cube
inline constexpr int kPusherGridSide = 30;       // build_pusher_grid: cubes per row
inline constexpr float kPileRollingResistance = 0.1f;  // build_pile: its balls (Material)

// The embedded default world: a 12 m x 12 m x 3 m room (floor, four walls), a table, shelves,
// and 58 dynamic models resting on the floor, the table and the shelves (boxes, planks, balls,
// capsules, a torus, a non-convex sculpture, three stacks). 8 spawn points.
Result<SceneInfo> build_default_world(World& world);

// The room (floor and walls, high enough to hold the grid) and `bodies` dynamic boxes and
// spheres in a jittered grid above the floor, so that they fall into a pile. 0..100000 bodies.
Result<SceneInfo> build_pile(World& world, int bodies, std::uint32_t seed);

// The networking scene: a 30 x 30 grid of 0.5 m dynamic cubes at 1 m pitch resting on a floor,
// and one kinematic box named "pusher" beside the grid at -x, for a bot to drive.
Result<SceneInfo> build_pusher_grid(World& world);

// A floor and `boxes` (1..1000) equal cubes of half extent kStackBoxHalf resting exactly on
// each other at x = z = 0, named "box_00", "box_01", ... from the bottom.
Result<SceneInfo> build_stack(World& world, int boxes);

// The large world: a grid of rooms_x x rooms_z rooms of 12 m x 12 m (inner), 3 m walls of
// 0.2 m between them, each inner wall with one door (1.2 m wide, 2.2 m high) at its middle, so
// that the rooms see each other only through the doors. One floor slab under all of them. In
// every room: a cross-shaped aisle (2.6 m wide) from door to door; in the four quadrants beside
// it, a 7 x 7 grid of cells at 0.6 m pitch, each a stack of 1..4 boxes of 0.3 m (or a ball of
// 0.15 m radius), all at rest; at the centre a kinematic turntable (2 m square, 0.1 m high)
// spinning about y with six small boxes riding on it, which therefore never sleep. `bodies`
// dynamic bodies in all (the six riders of each room included), spread evenly over the rooms.
// Four spawn points per room, in the aisles 3.4 m from the centre, looking at it. Names: the
// room "r<ix>_<iz>" (ix along +x, iz along +z) prefixes everything in it ("r1_2_box_0042",
// "r1_2_turntable", "spawn_r1_2_east"); walls are "wall_x<line>_<row>_a" etc.
struct LargeWorldDef {
  int rooms_x = 3, rooms_z = 3;  // 1..8 each
  int bodies = 5000;             // 0 .. 790 per room
  std::uint32_t seed = 1;
  float spin = 0.6f;  // rad/s of the turntables
};
inline constexpr float kLargeRoomPitch = 2 * kRoomHalf + 0.2f;  // room centre to room centre, m
inline constexpr float kDoorHalfWidth = 0.6f;                   // m
inline constexpr float kDoorHeight = 2.2f;                      // m
inline constexpr float kAisleHalf = 1.3f;                       // m, the cross-shaped aisle
// The centre of room (ix, iz), on the floor (y = 0).
Vec3 large_room_centre(const LargeWorldDef& def, int ix, int iz);
Result<SceneInfo> build_large_world(World& world, const LargeWorldDef& def = {});

// The default world's sculpture: a five-pointed star prism (not convex), coherent and closed,
// lying flat, centred at the origin: outer radius 0.22 m, 0.12 m thick.
Result<Mesh> sculpture_mesh();

}  // namespace vw::scenes
