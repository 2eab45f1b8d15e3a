#include "vw/world/scenes.hpp"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <functional>
#include <map>
#include <optional>
#include <random>
#include <utility>

#include "vw/geometry/primitives.hpp"
#include "vw/geometry/quaternion.hpp"

namespace vw::scenes {
namespace {

constexpr float kWallThickness = 0.2f;
constexpr float kFloorThickness = 0.5f;

// Colours as RGBA, for clients.
constexpr std::uint32_t rgba(std::uint32_t rgb) {
  return (rgb << 8) | 0xffu;
}

// A platform-independent uniform float in [lo, hi): std::uniform_real_distribution differs
// between standard libraries, std::mt19937's raw output does not.
float uniform(std::mt19937& rng, float lo, float hi) {
  return lo + (hi - lo) * static_cast<float>(rng() >> 8) * (1.0f / 16777216.0f);
}

Quat yaw_quat(float yaw) {
  return from_unit_axis_angle({0, 1, 0}, yaw);
}

std::string numbered(const char* stem, int n, int width = 2) {
  char buf[64];
  std::snprintf(buf, sizeof buf, "%s_%0*d", stem, width, n);
  return buf;
}

// Each distinct mesh is registered once and shared by every model of that shape.
class MeshCache {
 public:
  explicit MeshCache(World& world) : world_(world) {}

  Result<MeshId> get(const std::string& name, const std::function<Result<Mesh>()>& make) {
    if (auto it = ids_.find(name); it != ids_.end()) return it->second;
    auto mesh = make();
    if (!mesh) return fail("mesh \"" + name + "\": " + mesh.error().message);
    auto id = world_.add_mesh(name, std::move(*mesh));
    if (!id) return fail("mesh \"" + name + "\": " + id.error().message);
    ids_.emplace(name, *id);
    return *id;
  }
  Result<MeshId> box(const std::string& name, Vec3 half) {
    return get(name, [half] { return primitives::box(half); });
  }

 private:
  World& world_;
  std::map<std::string, MeshId> ids_;
};

struct Builder {
  World& world;
  std::string scene;
  MeshCache meshes{world};

  Result<ModelId> add(const std::string& name, MeshId mesh, ModelKind kind, const Pose& pose,
                      const Material& material) {
    ModelDef def;
    def.name = name;
    def.mesh = mesh;
    def.kind = kind;
    def.pose = pose;
    def.material = material;
    auto id = world.add_model(def);
    if (!id) return fail(scene + ": model \"" + name + "\": " + id.error().message);
    return *id;
  }
  Result<ModelId> add_box(const std::string& name, Vec3 half, const Pose& pose,
                          const Material& material, ModelKind kind = ModelKind::Stationary) {
    char mesh_name[96];
    std::snprintf(mesh_name, sizeof mesh_name, "box_%gx%gx%g", static_cast<double>(2 * half.x),
                  static_cast<double>(2 * half.y), static_cast<double>(2 * half.z));
    auto mesh = meshes.box(mesh_name, half);
    if (!mesh) return fail(scene + ": " + mesh.error().message);
    return add(name, *mesh, kind, pose, material);
  }
};

Material stationary_material(std::uint32_t rgb, float friction = 0.7f) {
  Material m;
  m.restitution = 0.2f;
  m.friction = friction;
  m.color = rgba(rgb);
  return m;
}

// Floor slab with its top at y = 0 and four walls around |x|, |z| <= half.
Result<void> add_room(Builder& b, float half, float wall_height) {
  const float outer = half + kWallThickness;
  const float t = kWallThickness / 2;
  const Material floor = stationary_material(0x8a8d91, 0.8f);
  const Material wall = stationary_material(0xd8cfc0);
  if (auto r = b.add_box("floor", {outer, kFloorThickness / 2, outer},
                         Pose::translation({0, -kFloorThickness / 2, 0}), floor);
      !r) {
    return std::unexpected(r.error());
  }
  const float y = wall_height / 2;
  const struct {
    const char* name;
    Vec3 half, centre;
  } walls[] = {
      {"wall_north", {outer, y, t}, {0, y, -(half + t)}},
      {"wall_south", {outer, y, t}, {0, y, half + t}},
      {"wall_east", {t, y, half}, {half + t, y, 0}},
      {"wall_west", {t, y, half}, {-(half + t), y, 0}},
  };
  for (const auto& w : walls) {
    if (auto r = b.add_box(w.name, w.half, Pose::translation(w.centre), wall); !r) {
      return std::unexpected(r.error());
    }
  }
  return {};
}

// Eight heads on a circle of `radius` at eye height, each looking at the centre.
std::vector<SpawnPoint> ring_spawns(float radius) {
  static const char* const kNames[] = {"south", "southeast", "east", "northeast",
                                       "north", "northwest", "west", "southwest"};
  std::vector<SpawnPoint> out;
  for (int i = 0; i < 8; ++i) {
    const float angle = static_cast<float>(i) * (kPi / 4);
    // South is +z (the north wall is at -z), east is +x.
    const Vec3 p{radius * std::sin(angle), kEyeHeight, radius * std::cos(angle)};
    // R_y(yaw) takes the eye's -z to (-sin yaw, 0, -cos yaw); point it at the centre.
    const float yaw = std::atan2(p.x, p.z);
    out.push_back({std::string("spawn_") + kNames[i], Pose{yaw_quat(yaw), p}});
  }
  return out;
}

struct Aabb {
  Vec3 lo{0.0f}, hi{0.0f};
};
Aabb world_aabb(const Mesh& mesh, const Pose& pose) {
  Aabb box{Vec3(1e30f), Vec3(-1e30f)};
  for (const Vec3& v : mesh.vertices) {
    const Vec3 w = pose.apply(v);
    box.lo = glm::min(box.lo, w);
    box.hi = glm::max(box.hi, w);
  }
  return box;
}

// Footprints on a support surface (xz rectangles), to place models without overlap.
struct Rect {
  float x0, z0, x1, z1;
  bool overlaps(const Rect& o) const { return x0 < o.x1 && o.x0 < x1 && z0 < o.z1 && o.z0 < z1; }
};

class Placer {
 public:
  explicit Placer(Rect region) : region_(region) {}
  void block(Rect r) { taken_.push_back(r); }

  // A random free spot for a footprint of half sizes (hx, hz), or nothing after many tries.
  std::optional<Vec2> find(std::mt19937& rng, float hx, float hz, float gap = 0.05f) {
    for (int attempt = 0; attempt < 500; ++attempt) {
      const float x = uniform(rng, region_.x0 + hx, region_.x1 - hx);
      const float z = uniform(rng, region_.z0 + hz, region_.z1 - hz);
      const Rect r{x - hx - gap, z - hz - gap, x + hx + gap, z + hz + gap};
      if (std::none_of(taken_.begin(), taken_.end(),
                       [&](const Rect& t) { return t.overlaps(r); })) {
        taken_.push_back({x - hx, z - hz, x + hx, z + hz});
        return Vec2{x, z};
      }
    }
    return std::nullopt;
  }

 private:
  Rect region_;
  std::vector<Rect> taken_;
};

struct Shape {
  std::string mesh_name;
  std::function<Result<Mesh>()> make;
  Quat base = Quat::identity();  // how it lies before its random yaw (a capsule on its side)
};

Material movable(std::uint32_t rgb, float density, float restitution, float friction) {
  Material m;
  m.density = density;
  m.restitution = restitution;
  m.friction = friction;
  m.color = rgba(rgb);
  return m;
}

// Places one model resting on `support_y` at a random free spot of `placer`, random yaw.
Result<void> place_on(Builder& b, Placer& placer, std::mt19937& rng, const std::string& name,
                      const Shape& shape, const Material& material, float support_y) {
  auto mesh_id = b.meshes.get(shape.mesh_name, shape.make);
  if (!mesh_id) return fail(b.scene + ": " + mesh_id.error().message);
  const Mesh* mesh = b.world.mesh(*mesh_id);
  if (!mesh) return fail(b.scene + ": mesh \"" + shape.mesh_name + "\" is not in the world");
  const Quat q = yaw_quat(uniform(rng, -kPi, kPi)) * shape.base;
  const Aabb local = world_aabb(*mesh, Pose{q, Vec3(0.0f)});
  const Vec3 half = (local.hi - local.lo) * 0.5f;
  auto spot = placer.find(rng, half.x, half.z);
  if (!spot) return fail(b.scene + ": no free spot for \"" + name + "\"");
  const Vec3 centre_offset = (local.hi + local.lo) * 0.5f;
  const Vec3 p{spot->x - centre_offset.x, support_y - local.lo.y, spot->y - centre_offset.z};
  if (auto r = b.add(name, *mesh_id, ModelKind::Dynamic, Pose{q, p}, material); !r) {
    return std::unexpected(r.error());
  }
  return {};
}

}  // namespace

Result<Mesh> sculpture_mesh() {
  constexpr std::uint32_t kPoints = 5, kRing = 2 * kPoints;
  constexpr float kOuter = 0.22f, kInner = 0.09f, kHalfHeight = 0.06f;
  Mesh m;
  for (float y : {kHalfHeight, -kHalfHeight}) {
    for (std::uint32_t i = 0; i < kRing; ++i) {
      const float angle = static_cast<float>(i) * (2 * kPi / kRing);
      const float r = (i % 2 == 0) ? kOuter : kInner;
      m.vertices.push_back({r * std::cos(angle), y, r * std::sin(angle)});
    }
  }
  const std::uint32_t top_centre = 2 * kRing, bottom_centre = 2 * kRing + 1;
  m.vertices.push_back({0, kHalfHeight, 0});
  m.vertices.push_back({0, -kHalfHeight, 0});
  // Angles grow from +x towards +z, which is clockwise seen from +y: the caps fan backwards.
  // A star is star-shaped from its centre, so the fans do not overlap.
  for (std::uint32_t i = 0; i < kRing; ++i) {
    const std::uint32_t j = (i + 1) % kRing;
    const std::uint32_t ti = i, tj = j, bi = kRing + i, bj = kRing + j;
    m.triangles.push_back({top_centre, tj, ti});
    m.triangles.push_back({bottom_centre, bi, bj});
    m.triangles.push_back({ti, tj, bj});
    m.triangles.push_back({ti, bj, bi});
  }
  if (auto ok = validate_mesh(m); !ok) return std::unexpected(ok.error());
  return m;
}

Result<SceneInfo> build_default_world(World& world) {
  Builder b{world, "default world"};
  if (auto r = add_room(b, kRoomHalf, kWallHeight); !r) return std::unexpected(r.error());

  // Table: top at y = 0.75 on four legs.
  const Vec3 table{-2.5f, 0.0f, 2.0f};
  const Vec3 table_half{1.0f, 0.025f, 0.6f};
  const float table_top = 0.75f;
  const Material wood = stationary_material(0x8b5a2b, 0.6f);
  if (auto r = b.add_box("table_top", table_half,
                         Pose::translation(table + Vec3(0, table_top - table_half.y, 0)), wood);
      !r) {
    return std::unexpected(r.error());
  }
  const float leg_half_height = (table_top - 2 * table_half.y) / 2;
  const float leg_x[] = {-0.9f, 0.9f, 0.9f, -0.9f}, leg_z[] = {-0.5f, -0.5f, 0.5f, 0.5f};
  for (int i = 0; i < 4; ++i) {
    const Vec3 at = table + Vec3(leg_x[i], leg_half_height, leg_z[i]);
    if (auto r = b.add_box(numbered("table_leg", i + 1, 1), {0.04f, leg_half_height, 0.04f},
                           Pose::translation(at), wood);
        !r) {
      return std::unexpected(r.error());
    }
  }

  // Shelves against the north wall: two side panels and three boards.
  const Vec3 shelf{2.5f, 0.0f, -(kRoomHalf - 0.25f)};
  const float shelf_half_depth = 0.2f, board_half_width = 1.0f, board_half_thick = 0.02f;
  const float board_tops[] = {0.45f, 0.95f, 1.45f};
  const Material light_wood = stationary_material(0xc8a165, 0.6f);
  for (int i = 0; i < 3; ++i) {
    const Vec3 at = shelf + Vec3(0, board_tops[i] - board_half_thick, 0);
    if (auto r = b.add_box(numbered("shelf_board", i + 1, 1),
                           {board_half_width, board_half_thick, shelf_half_depth},
                           Pose::translation(at), light_wood);
        !r) {
      return std::unexpected(r.error());
    }
  }
  const float side_half_height = 0.8f;
  for (int side = 0; side < 2; ++side) {
    const float x = (side == 0 ? -1.0f : 1.0f) * (board_half_width + 0.02f);
    if (auto r = b.add_box(side == 0 ? "shelf_side_west" : "shelf_side_east",
                           {0.02f, side_half_height, shelf_half_depth},
                           Pose::translation(shelf + Vec3(x, side_half_height, 0)), light_wood);
        !r) {
      return std::unexpected(r.error());
    }
  }

  // The movable shapes, each mesh registered once.
  const Quat on_side = from_unit_axis_angle({0, 0, 1}, kPi / 2);
  const Shape box_small{"box_small", [] { return primitives::box(Vec3(0.1f)); }};
  const Shape box_medium{"box_medium", [] { return primitives::box(Vec3(0.15f)); }};
  const Shape box_large{"box_large", [] { return primitives::box(Vec3(0.25f)); }};
  const Shape plank{"plank", [] { return primitives::box({0.4f, 0.03f, 0.1f}); }};
  const Shape ball_small{"ball_small", [] { return primitives::ico_sphere(0.1f, 2); }};
  const Shape ball_large{"ball_large", [] { return primitives::ico_sphere(0.15f, 2); }};
  const Shape capsule{"capsule", [] { return primitives::capsule(0.06f, 0.12f, 16, 4); }, on_side};
  const Shape torus{"torus", [] { return primitives::torus(0.2f, 0.05f, 32, 12); }};
  const Shape sculpture{"sculpture", [] { return sculpture_mesh(); }};

  static constexpr std::uint32_t kBoxColours[] = {0xb08d57, 0xc49a6c, 0x9c6b3e,
                                                  0xd2b48c, 0xa0522d, 0xcd853f};
  static constexpr std::uint32_t kBallColours[] = {0xe63946, 0x457b9d, 0xf4d35e,
                                                   0x2a9d8f, 0xf77f00, 0x9b5de5};
  int boxes = 0, planks = 0, balls = 0, capsules = 0;
  auto box_material = [&] { return movable(kBoxColours[boxes % 6], 500, 0.2f, 0.6f); };
  auto ball_material = [&] { return movable(kBallColours[balls % 6], 400, 0.6f, 0.5f); };

  std::mt19937 rng(20240611u);
  const float inner = kRoomHalf - 0.4f;
  Placer floor({-inner, -inner, inner, inner});
  floor.block({-0.6f, -0.6f, 0.6f, 0.6f});  // the centre stays clear: a ray down hits the floor
  floor.block({table.x - table_half.x - 0.1f, table.z - table_half.z - 0.1f,
               table.x + table_half.x + 0.1f, table.z + table_half.z + 0.1f});
  floor.block({shelf.x - 1.2f, -kRoomHalf, shelf.x + 1.2f, shelf.z + shelf_half_depth + 0.2f});
  const std::vector<SpawnPoint> spawns = ring_spawns(4.6f);
  for (const SpawnPoint& s : spawns) {
    floor.block({s.pose.p.x - 0.5f, s.pose.p.z - 0.5f, s.pose.p.x + 0.5f, s.pose.p.z + 0.5f});
  }

  const std::pair<const Shape*, int> on_floor[] = {
      {&box_small, 6},  {&box_medium, 5}, {&box_large, 4}, {&plank, 3},    {&ball_small, 5},
      {&ball_large, 4}, {&capsule, 5},    {&torus, 1},     {&sculpture, 1}};
  for (const auto& [shape, count] : on_floor) {
    for (int i = 0; i < count; ++i) {
      std::string name;
      Material material;
      if (shape == &plank) {
        name = numbered("plank", ++planks);
        material = movable(0xdeb887, 550, 0.15f, 0.6f);
      } else if (shape == &ball_small || shape == &ball_large) {
        material = ball_material();
        name = numbered("ball", ++balls);
      } else if (shape == &capsule) {
        name = numbered("capsule", ++capsules);
        material = movable(0x20b2aa, 700, 0.3f, 0.5f);
      } else if (shape == &torus) {
        name = "torus";
        material = movable(0xd4af37, 900, 0.3f, 0.5f);
      } else if (shape == &sculpture) {
        name = "sculpture";
        material = movable(0xf0ece2, 2400, 0.1f, 0.7f);
      } else {
        material = box_material();
        name = numbered("box", ++boxes);
      }
      if (auto r = place_on(b, floor, rng, name, *shape, material, 0.0f); !r) {
        return std::unexpected(r.error());
      }
    }
  }

  // Three stacks of three medium boxes on the floor.
  auto medium = b.meshes.get(box_medium.mesh_name, box_medium.make);
  if (!medium) return fail(b.scene + ": " + medium.error().message);
  for (int s = 0; s < 3; ++s) {
    const Quat q = yaw_quat(uniform(rng, -kPi, kPi));
    const float reach = 0.15f * std::sqrt(2.0f);  // footprint bound for any yaw
    auto spot = floor.find(rng, reach, reach);
    if (!spot) return fail(b.scene + ": no free spot for a stack");
    for (int level = 0; level < 3; ++level) {
      const Vec3 p{spot->x, 0.15f + 0.3f * static_cast<float>(level), spot->y};
      if (auto r = b.add(numbered("box", ++boxes), *medium, ModelKind::Dynamic, Pose{q, p},
                         box_material());
          !r) {
        return std::unexpected(r.error());
      }
    }
  }

  // On the table: four small boxes and two small balls.
  Placer top({table.x - table_half.x + 0.05f, table.z - table_half.z + 0.05f,
              table.x + table_half.x - 0.05f, table.z + table_half.z - 0.05f});
  for (int i = 0; i < 6; ++i) {
    const bool ball = i >= 4;
    const std::string name = ball ? numbered("ball", ++balls) : numbered("box", ++boxes);
    const Material material = ball ? ball_material() : box_material();
    if (auto r = place_on(b, top, rng, name, ball ? ball_small : box_small, material, table_top);
        !r) {
      return std::unexpected(r.error());
    }
  }

  // On the shelves: three boxes per board, small and medium alternating.
  for (int board = 0; board < 3; ++board) {
    for (int slot = 0; slot < 3; ++slot) {
      const bool small = (board + slot) % 2 == 0;
      const Shape& shape = small ? box_small : box_medium;
      auto mesh = b.meshes.get(shape.mesh_name, shape.make);
      if (!mesh) return fail(b.scene + ": " + mesh.error().message);
      const float half = small ? 0.1f : 0.15f;
      const Vec3 p{shelf.x + 0.6f * static_cast<float>(slot - 1), board_tops[board] + half,
                   shelf.z};
      const Quat q = yaw_quat(uniform(rng, -0.3f, 0.3f));
      if (auto r = b.add(numbered("box", ++boxes), *mesh, ModelKind::Dynamic, Pose{q, p},
                         box_material());
          !r) {
        return std::unexpected(r.error());
      }
    }
  }

  return SceneInfo{"default", spawns};
}

Result<SceneInfo> build_pile(World& world, int bodies, std::uint32_t seed) {
  if (bodies < 0 || bodies > 100000) {
    return fail("pile: bodies must be in 0..100000, got " + std::to_string(bodies));
  }
  Builder b{world, "pile"};
  constexpr float kHalf = 0.2f, kPitch = 0.7f, kLayerPitch = 0.5f, kJitter = 0.04f;
  const int per_row = static_cast<int>((2 * (kRoomHalf - 0.4f)) / kPitch);
  const int per_layer = per_row * per_row;
  const int layers = (bodies + per_layer - 1) / per_layer;
  const float bottom = 0.5f;
  const float top = bottom + kLayerPitch * static_cast<float>(std::max(layers - 1, 0)) + kHalf;
  if (auto r = add_room(b, kRoomHalf, std::max(kWallHeight, top + 1.0f)); !r) {
    return std::unexpected(r.error());
  }
  auto box = b.meshes.box("pile_box", Vec3(kHalf));
  if (!box) return fail(b.scene + ": " + box.error().message);
  auto ball = b.meshes.get("pile_ball", [] { return primitives::ico_sphere(kHalf, 2); });
  if (!ball) return fail(b.scene + ": " + ball.error().message);

  std::mt19937 rng(seed);
  const float start = -0.5f * kPitch * static_cast<float>(per_row - 1);
  for (int i = 0; i < bodies; ++i) {
    const int layer = i / per_layer, row = (i % per_layer) / per_row, col = i % per_row;
    const Vec3 p{start + kPitch * static_cast<float>(col) + uniform(rng, -kJitter, kJitter),
                 bottom + kLayerPitch * static_cast<float>(layer),
                 start + kPitch * static_cast<float>(row) + uniform(rng, -kJitter, kJitter)};
    const Quat q = yaw_quat(uniform(rng, -kPi, kPi));
    const bool is_ball = rng() % 5 < 2;  // 40 % spheres
    const std::uint32_t colour =
        is_ball ? 0x457b9du + static_cast<std::uint32_t>(rng() % 64) * 0x010000u : 0xb08d57u;
    Material m = movable(colour, 500, is_ball ? 0.5f : 0.2f, 0.6f);
    if (is_ball) m.rolling_resistance = kPileRollingResistance;  // balls come to rest
    if (auto r = b.add(numbered(is_ball ? "ball" : "box", i, 5), is_ball ? *ball : *box,
                       ModelKind::Dynamic, Pose{q, p}, m);
        !r) {
      return std::unexpected(r.error());
    }
  }
  return SceneInfo{"pile", ring_spawns(4.6f)};
}

Vec3 large_room_centre(const LargeWorldDef& def, int ix, int iz) {
  return {kLargeRoomPitch * (static_cast<float>(ix) - 0.5f * static_cast<float>(def.rooms_x - 1)),
          0.0f,
          kLargeRoomPitch * (static_cast<float>(iz) - 0.5f * static_cast<float>(def.rooms_z - 1))};
}

Result<SceneInfo> build_large_world(World& world, const LargeWorldDef& def) {
  constexpr int kCellsPerSide = 7, kMaxLevels = 4, kRiders = 6;
  constexpr float kCellPitch = 0.6f, kBoxHalf = 0.15f, kBallRadius = 0.15f, kGap = 0.001f;
  constexpr float kRiderHalf = 0.1f;
  const Vec3 turntable_half{1.0f, 0.05f, 1.0f};
  constexpr int kCells = 4 * kCellsPerSide * kCellsPerSide;
  constexpr int kPerRoomMax = kCells * kMaxLevels + kRiders;
  if (def.rooms_x < 1 || def.rooms_x > 8 || def.rooms_z < 1 || def.rooms_z > 8) {
    return fail("large world: rooms_x and rooms_z must be in 1..8, got " +
                std::to_string(def.rooms_x) + " x " + std::to_string(def.rooms_z));
  }
  const int rooms = def.rooms_x * def.rooms_z;
  if (def.bodies < 0 || def.bodies > rooms * kPerRoomMax) {
    return fail("large world: bodies must be in 0.." + std::to_string(rooms * kPerRoomMax) +
                " for " + std::to_string(rooms) + " rooms, got " + std::to_string(def.bodies));
  }
  Builder b{world, "large world"};
  const float half = kRoomHalf, t = kWallThickness / 2;
  const float extent_x = 0.5f * kLargeRoomPitch * static_cast<float>(def.rooms_x) + t;
  const float extent_z = 0.5f * kLargeRoomPitch * static_cast<float>(def.rooms_z) + t;
  if (auto r = b.add_box("floor", {extent_x, kFloorThickness / 2, extent_z},
                         Pose::translation({0, -kFloorThickness / 2, 0}),
                         stationary_material(0x8a8d91, 0.8f));
      !r) {
    return std::unexpected(r.error());
  }

  // Walls: along z on the lines x = const (between columns), along x on z = const (between
  // rows, spanning the corners). Inner walls have a door at the middle of each room's side:
  // two pieces beside it and a lintel above.
  const Material wall = stationary_material(0xd8cfc0);
  const float lintel_half = (kWallHeight - kDoorHeight) / 2;
  auto add_wall = [&](const std::string& stem, bool along_x, float line, float centre,
                      float half_len, bool door) -> Result<void> {
    auto piece = [&](const std::string& name, float from, float to, float y0,
                     float y1) -> Result<void> {
      const float mid = (from + to) / 2, len = (to - from) / 2, hy = (y1 - y0) / 2;
      const Vec3 at = along_x ? Vec3{mid, y0 + hy, line} : Vec3{line, y0 + hy, mid};
      const Vec3 h = along_x ? Vec3{len, hy, t} : Vec3{t, hy, len};
      if (auto r = b.add_box(name, h, Pose::translation(at), wall); !r) {
        return std::unexpected(r.error());
      }
      return {};
    };
    if (!door) return piece(stem, centre - half_len, centre + half_len, 0, kWallHeight);
    if (auto r = piece(stem + "_a", centre - half_len, centre - kDoorHalfWidth, 0, kWallHeight);
        !r) {
      return r;
    }
    if (auto r = piece(stem + "_b", centre + kDoorHalfWidth, centre + half_len, 0, kWallHeight);
        !r) {
      return r;
    }
    return piece(stem + "_lintel", centre - kDoorHalfWidth, centre + kDoorHalfWidth, kDoorHeight,
                 kDoorHeight + 2 * lintel_half);
  };
  for (int line = 0; line <= def.rooms_x; ++line) {
    const float x =
        kLargeRoomPitch * (static_cast<float>(line) - 0.5f * static_cast<float>(def.rooms_x));
    const bool inner = line > 0 && line < def.rooms_x;
    for (int iz = 0; iz < def.rooms_z; ++iz) {
      const float cz = large_room_centre(def, 0, iz).z;
      const std::string stem = "wall_x" + std::to_string(line) + "_" + std::to_string(iz);
      if (auto r = add_wall(stem, false, x, cz, half, inner); !r) return std::unexpected(r.error());
    }
  }
  for (int line = 0; line <= def.rooms_z; ++line) {
    const float z =
        kLargeRoomPitch * (static_cast<float>(line) - 0.5f * static_cast<float>(def.rooms_z));
    const bool inner = line > 0 && line < def.rooms_z;
    for (int ix = 0; ix < def.rooms_x; ++ix) {
      const float cx = large_room_centre(def, ix, 0).x;
      const std::string stem = "wall_z" + std::to_string(line) + "_" + std::to_string(ix);
      if (auto r = add_wall(stem, true, z, cx, half + 2 * t, inner); !r) {
        return std::unexpected(r.error());
      }
    }
  }

  auto box = b.meshes.box("large_box", Vec3(kBoxHalf));
  if (!box) return fail(b.scene + ": " + box.error().message);
  auto ball = b.meshes.get("large_ball", [] { return primitives::ico_sphere(kBallRadius, 2); });
  if (!ball) return fail(b.scene + ": " + ball.error().message);
  auto rider = b.meshes.box("large_rider", Vec3(kRiderHalf));
  if (!rider) return fail(b.scene + ": " + rider.error().message);
  auto table = b.meshes.box("large_turntable", turntable_half);
  if (!table) return fail(b.scene + ": " + table.error().message);

  static constexpr std::uint32_t kRoomColours[] = {0xb08d57, 0xc49a6c, 0x9c6b3e, 0xd2b48c,
                                                   0xa0522d, 0xcd853f, 0xdeb887, 0xbc8f8f};
  static constexpr std::uint32_t kBallColours[] = {0xe63946, 0x457b9d, 0xf4d35e,
                                                   0x2a9d8f, 0xf77f00, 0x9b5de5};
  std::mt19937 rng(def.seed);
  std::vector<SpawnPoint> spawns;
  for (int iz = 0; iz < def.rooms_z; ++iz) {
    for (int ix = 0; ix < def.rooms_x; ++ix) {
      const int room = iz * def.rooms_x + ix;
      const Vec3 c = large_room_centre(def, ix, iz);
      const std::string prefix = "r" + std::to_string(ix) + "_" + std::to_string(iz);
      const std::uint32_t colour = kRoomColours[room % 8];
      // This room's share of the bodies, the riders first.
      const int quota = def.bodies / rooms + (room < def.bodies % rooms ? 1 : 0);
      const int riders = std::min(kRiders, quota);

      // The turntable and its riders.
      ModelDef spinner;
      spinner.name = prefix + "_turntable";
      spinner.mesh = *table;
      spinner.kind = ModelKind::Kinematic;
      spinner.pose = Pose::translation(c + Vec3(0, turntable_half.y, 0));
      spinner.material = movable(0x4a4e69, 500, 0.1f, 0.9f);
      spinner.angular_velocity = {0, (room % 2 == 0 ? 1.0f : -1.0f) * def.spin, 0};
      if (auto r = world.add_model(spinner); !r) {
        return fail(b.scene + ": model \"" + spinner.name + "\": " + r.error().message);
      }
      for (int i = 0; i < riders; ++i) {
        const float a = static_cast<float>(i) * (2 * kPi / kRiders);
        const Vec3 p = c + Vec3(0.65f * std::cos(a), 2 * turntable_half.y + kRiderHalf + kGap,
                                0.65f * std::sin(a));
        if (auto r = b.add(prefix + "_rider_" + std::to_string(i), *rider, ModelKind::Dynamic,
                           Pose{yaw_quat(-a), p}, movable(0xf4d35e, 400, 0.1f, 0.9f));
            !r) {
          return std::unexpected(r.error());
        }
      }

      // How many bodies each cell holds (0..4): random, then evened out to the quota.
      std::vector<int> height(kCells);
      for (int& h : height) h = 1 + static_cast<int>(rng() % kMaxLevels);
      int total = 0;
      for (int h : height) total += h;
      const int want = quota - riders;
      while (total > want) {
        int& h = height[rng() % kCells];
        if (h > 0) --h, --total;
      }
      while (total < want) {
        int& h = height[rng() % kCells];
        if (h < kMaxLevels) ++h, ++total;
      }

      int n = 0;
      for (int cell = 0; cell < kCells; ++cell) {
        if (height[cell] == 0) continue;
        const int quadrant = cell / (kCellsPerSide * kCellsPerSide);
        const int k = cell % (kCellsPerSide * kCellsPerSide);
        const float sx = (quadrant & 1) ? 1.0f : -1.0f, sz = (quadrant & 2) ? 1.0f : -1.0f;
        const float u = kAisleHalf + kCellPitch * (0.5f + static_cast<float>(k % kCellsPerSide));
        const float v = kAisleHalf + kCellPitch * (0.5f + static_cast<float>(k / kCellsPerSide));
        const Vec3 base = c + Vec3(sx * u, 0, sz * v);
        const Quat q = yaw_quat(uniform(rng, -kPi, kPi));
        char name[64];
        if (height[cell] == 1 && rng() % 10 < 3) {  // a ball on the floor
          std::snprintf(name, sizeof name, "%s_ball_%04d", prefix.c_str(), n++);
          if (auto r = b.add(name, *ball, ModelKind::Dynamic,
                             Pose{q, base + Vec3(0, kBallRadius + kGap, 0)},
                             movable(kBallColours[rng() % 6], 400, 0.4f, 0.6f));
              !r) {
            return std::unexpected(r.error());
          }
          continue;
        }
        for (int level = 0; level < height[cell]; ++level) {
          const float h = kBoxHalf + static_cast<float>(level) * (2 * kBoxHalf + kGap) + kGap;
          std::snprintf(name, sizeof name, "%s_box_%04d", prefix.c_str(), n++);
          if (auto r = b.add(name, *box, ModelKind::Dynamic, Pose{q, base + Vec3(0, h, 0)},
                             movable(colour, 500, 0.1f, 0.7f));
              !r) {
            return std::unexpected(r.error());
          }
        }
      }

      // Spawn points in the aisles, looking at the turntable.
      static const char* const kSides[] = {"east", "north", "west", "south"};
      for (int i = 0; i < 4; ++i) {
        const float angle = static_cast<float>(i) * (kPi / 2);
        const Vec3 off{3.4f * std::cos(angle), kEyeHeight, -3.4f * std::sin(angle)};
        spawns.push_back({"spawn_" + prefix + "_" + kSides[i],
                          Pose{yaw_quat(std::atan2(off.x, off.z)), c + off}});
      }
    }
  }
  return SceneInfo{"large", spawns};
}

Result<SceneInfo> build_pusher_grid(World& world) {
  Builder b{world, "pusher grid"};
  constexpr float kPitch = 1.0f, kFloorHalf = 20.0f;
  if (auto r = b.add_box("floor", {kFloorHalf, kFloorThickness / 2, kFloorHalf},
                         Pose::translation({0, -kFloorThickness / 2, 0}),
                         stationary_material(0x8a8d91, 0.8f));
      !r) {
    return std::unexpected(r.error());
  }
  auto cube = b.meshes.box("cube", Vec3(kPusherCubeHalf));
  if (!cube) return fail(b.scene + ": " + cube.error().message);
  const float start = -0.5f * kPitch * static_cast<float>(kPusherGridSide - 1);
  for (int row = 0; row < kPusherGridSide; ++row) {
    for (int col = 0; col < kPusherGridSide; ++col) {
      const Vec3 p{start + kPitch * static_cast<float>(col), kPusherCubeHalf,
                   start + kPitch * static_cast<float>(row)};
      const std::uint32_t colour = (row + col) % 2 == 0 ? 0xe63946 : 0x457b9d;
      if (auto r =
              b.add(numbered("cube", row * kPusherGridSide + col, 3), *cube, ModelKind::Dynamic,
                    Pose::translation(p), movable(colour, 500, 0.2f, 0.6f));
          !r) {
        return std::unexpected(r.error());
      }
    }
  }
  const Vec3 pusher_half{1.0f, 0.5f, 1.0f};
  const Vec3 pusher_at{start - 2.5f, pusher_half.y, 0.0f};
  if (auto r = b.add_box("pusher", pusher_half, Pose::translation(pusher_at),
                         movable(0xf4d35e, 500, 0.2f, 0.6f), ModelKind::Kinematic);
      !r) {
    return std::unexpected(r.error());
  }
  return SceneInfo{"pusher_grid", ring_spawns(kFloorHalf - 1.0f)};
}

Result<SceneInfo> build_stack(World& world, int boxes) {
  if (boxes < 1 || boxes > 1000) {
    return fail("stack: boxes must be in 1..1000, got " + std::to_string(boxes));
  }
  Builder b{world, "stack"};
  if (auto r = b.add_box("floor", {5.0f, kFloorThickness / 2, 5.0f},
                         Pose::translation({0, -kFloorThickness / 2, 0}),
                         stationary_material(0x8a8d91, 0.8f));
      !r) {
    return std::unexpected(r.error());
  }
  auto box = b.meshes.box("stack_box", Vec3(kStackBoxHalf));
  if (!box) return fail(b.scene + ": " + box.error().message);
  for (int i = 0; i < boxes; ++i) {
    const Vec3 p{0, kStackBoxHalf * static_cast<float>(2 * i + 1), 0};
    if (auto r = b.add(numbered("box", i), *box, ModelKind::Dynamic, Pose::translation(p),
                       movable(i % 2 == 0 ? 0xb08d57 : 0xcd853f, 500, 0.0f, 0.6f));
        !r) {
      return std::unexpected(r.error());
    }
  }
  return SceneInfo{"stack", ring_spawns(3.0f)};
}

}  // namespace vw::scenes
