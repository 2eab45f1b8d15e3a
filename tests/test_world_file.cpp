// World files (docs/WORLD_FORMAT.md) and the scene builders (vw::scenes).
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <set>
#include <string>
#include <vector>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "test_helpers.hpp"
#include "vw/geometry/mesh_check.hpp"
#include "vw/geometry/primitives.hpp"
#include "vw/world/scenes.hpp"
#include "vw/world/world.hpp"
#include "vw/world/world_file.hpp"

namespace fs = std::filesystem;
using vwtest::near_vec;

namespace {

const std::string kWorlds = std::string(VW_TEST_DATA) + "/worlds/";
constexpr float kS = 0.70710678f;

const vw::WorldFile::ModelEntry* model(const vw::WorldFile& f, const std::string& name) {
  for (const auto& m : f.models) {
    if (m.def.name == name) return &m;
  }
  return nullptr;
}

bool same_rot(const vw::Quat& a, const vw::Quat& b, float tol = 1e-5f) {
  return vw::same_rotation(a, b, tol);
}

struct Box {
  vw::Vec3 lo{1e30f}, hi{-1e30f};
};
Box world_box(const vw::World& w, vw::ModelId id) {
  const auto info = w.info(id);
  Box b;
  for (const vw::Vec3& v : w.mesh(info->mesh)->vertices) {
    const vw::Vec3 p = info->pose.apply(v);
    b.lo = glm::min(b.lo, p);
    b.hi = glm::max(b.hi, p);
  }
  return b;
}
// Overlap deeper than `tol` on every axis (resting contact is not overlap).
bool overlap(const Box& a, const Box& b, float tol = 1e-4f) {
  for (int i = 0; i < 3; ++i) {
    if (std::min(a.hi[i], b.hi[i]) - std::max(a.lo[i], b.lo[i]) <= tol) return false;
  }
  return true;
}

// A temporary directory for files the tests write.
class TempDir {
 public:
  TempDir() {
    char tmpl[] = "/tmp/vw-world-file-XXXXXX";
    path_ = mkdtemp(tmpl);
  }
  ~TempDir() { fs::remove_all(path_); }
  std::string write(const std::string& name, const std::string& text) const {
    const fs::path p = fs::path(path_) / name;
    std::ofstream(p, std::ios::binary) << text;
    return p.string();
  }
  const std::string& path() const { return path_; }

 private:
  std::string path_;
};

// A unit cube (half extent 0.5) as glTF buffer bytes: 8 float positions, 36 u16 indices.
std::string cube_buffer() {
  const float v[8][3] = {{-.5f, -.5f, -.5f}, {.5f, -.5f, -.5f}, {.5f, .5f, -.5f}, {-.5f, .5f, -.5f},
                         {-.5f, -.5f, .5f},  {.5f, -.5f, .5f},  {.5f, .5f, .5f},  {-.5f, .5f, .5f}};
  const std::uint16_t f[36] = {0, 2, 1, 0, 3, 2, 4, 5, 6, 4, 6, 7, 0, 1, 5, 0, 5, 4,
                               3, 7, 6, 3, 6, 2, 0, 4, 7, 0, 7, 3, 1, 2, 6, 1, 6, 5};
  std::string out(sizeof v + sizeof f, '\0');
  std::memcpy(out.data(), v, sizeof v);
  std::memcpy(out.data() + sizeof v, f, sizeof f);
  return out;
}

// A glTF document over cube_buffer() with the given nodes; buffer 0 gets `buffer` as its fields.
nlohmann::json cube_gltf(const nlohmann::json& nodes, const nlohmann::json& buffer) {
  nlohmann::json scene_nodes = nlohmann::json::array();
  for (std::size_t i = 0; i < nodes.size(); ++i) scene_nodes.push_back(i);
  nlohmann::json b = buffer;
  b["byteLength"] = 96 + 72;
  return {{"asset", {{"version", "2.0"}}},
          {"scenes", {{{"nodes", scene_nodes}}}},
          {"nodes", nodes},
          {"meshes", {{{"primitives", {{{"attributes", {{"POSITION", 0}}}, {"indices", 1}}}}}}},
          {"accessors",
           {{{"bufferView", 0}, {"componentType", 5126}, {"count", 8}, {"type", "VEC3"}},
            {{"bufferView", 1}, {"componentType", 5123}, {"count", 36}, {"type", "SCALAR"}}}},
          {"bufferViews",
           {{{"buffer", 0}, {"byteOffset", 0}, {"byteLength", 96}},
            {{"buffer", 0}, {"byteOffset", 96}, {"byteLength", 72}}}},
          {"buffers", {b}}};
}

std::string glb(const std::string& json_text, const std::string& bin) {
  auto pad = [](std::string s, char c) {
    while (s.size() % 4) s.push_back(c);
    return s;
  };
  const std::string j = pad(json_text, ' '), b = pad(bin, '\0');
  auto u32 = [](std::uint32_t v) { return std::string(reinterpret_cast<const char*>(&v), 4); };
  const auto total = static_cast<std::uint32_t>(12 + 8 + j.size() + 8 + b.size());
  return "glTF" + u32(2) + u32(total) + u32(static_cast<std::uint32_t>(j.size())) +
         u32(0x4E4F534Au) + j + u32(static_cast<std::uint32_t>(b.size())) + u32(0x004E4942u) + b;
}

}  // namespace

// --- the examples ------------------------------------------------------------------------------

TEST(WorldFile, RoomExampleReadsEveryField) {
  auto f = vw::read_world_file(kWorlds + "room.json");
  ASSERT_TRUE(f) << f.error().message;
  EXPECT_EQ(f->name, "small room");
  ASSERT_TRUE(f->gravity);
  EXPECT_TRUE(near_vec(*f->gravity, {0, -9.81f, 0}, 1e-6f));
  EXPECT_EQ(f->models.size(), 12u);
  EXPECT_EQ(f->meshes.size(), 10u) << "the unused mesh is dropped";
  int kinds[3] = {0, 0, 0};
  for (const auto& m : f->models) ++kinds[static_cast<int>(m.def.kind)];
  EXPECT_EQ(kinds[static_cast<int>(vw::ModelKind::Stationary)], 4);
  EXPECT_EQ(kinds[static_cast<int>(vw::ModelKind::Dynamic)], 7);
  EXPECT_EQ(kinds[static_cast<int>(vw::ModelKind::Kinematic)], 1);

  const auto* crate2 = model(*f, "crate_2");
  ASSERT_NE(crate2, nullptr);
  EXPECT_TRUE(same_rot(crate2->def.pose.q, {kS, 0, kS, 0}));
  EXPECT_TRUE(near_vec(crate2->def.pose.p, {1, 0.75f, 0}, 1e-6f));
  EXPECT_FLOAT_EQ(crate2->def.material.mass, 12.5f);
  EXPECT_EQ(crate2->def.material.color, 0x804020ffu);
  EXPECT_EQ(f->meshes[crate2->mesh].name, "crate");

  const auto* crate1 = model(*f, "crate_1");
  ASSERT_NE(crate1, nullptr);
  EXPECT_FLOAT_EQ(crate1->def.material.density, 600);
  EXPECT_FLOAT_EQ(crate1->def.material.restitution, 0.1f);
  EXPECT_FLOAT_EQ(crate1->def.material.friction, 0.7f);
  EXPECT_EQ(crate1->def.material.color, 0xa0522dffu);
  EXPECT_EQ(crate1->mesh, crate2->mesh) << "models of one mesh share it";

  // ypr_deg [90, 0, 0] is the yaw by 90 degrees about y.
  const auto* east = model(*f, "wall_east");
  ASSERT_NE(east, nullptr);
  EXPECT_TRUE(same_rot(east->def.pose.q, {kS, 0, kS, 0}));
  const auto* rod = model(*f, "rod");
  ASSERT_NE(rod, nullptr);
  EXPECT_TRUE(same_rot(rod->def.pose.q, {kS, 0, 0, kS}));  // roll 90 about z

  const auto* ball = model(*f, "ball");
  ASSERT_NE(ball, nullptr);
  EXPECT_EQ(ball->def.material.color, 0xe6394680u);
  EXPECT_TRUE(near_vec(ball->def.linear_velocity, {0.5f, 0, 0}, 0));
  EXPECT_TRUE(near_vec(ball->def.angular_velocity, {0, 1, 0}, 0));
  const auto* floor = model(*f, "floor");
  ASSERT_NE(floor, nullptr);
  EXPECT_EQ(floor->def.kind, vw::ModelKind::Stationary);
  EXPECT_EQ(floor->def.material.color, 0x808080ffu);
  const auto* door = model(*f, "door");
  ASSERT_NE(door, nullptr);
  EXPECT_EQ(door->def.kind, vw::ModelKind::Kinematic);
  EXPECT_EQ(f->meshes[door->mesh].shape, vw::ShapeKind::Convex);

  ASSERT_EQ(f->spawns.size(), 2u);
  EXPECT_EQ(f->spawns[0].name, "entrance");
  EXPECT_TRUE(near_vec(f->spawns[0].pose.p, {0, 1.7f, 3}, 1e-6f));
  EXPECT_EQ(f->spawns[1].name, "corner");
  EXPECT_TRUE(same_rot(f->spawns[1].pose.q, {0.9238795f, 0, 0.3826834f, 0}));
}

TEST(WorldFile, RoomLoadsIntoAWorld) {
  vw::World world;
  auto info = vw::load_world_file(world, kWorlds + "room.json");
  ASSERT_TRUE(info) << info.error().message;
  EXPECT_EQ(info->name, "small room");
  EXPECT_EQ(info->spawns.size(), 2u);
  EXPECT_EQ(world.model_count(), 12u);
  EXPECT_EQ(world.mesh_count(), 10u);
  auto id = world.find("crate_2");
  ASSERT_TRUE(id);
  const auto crate = world.info(*id);
  EXPECT_EQ(crate->kind, vw::ModelKind::Dynamic);
  EXPECT_TRUE(near_vec(crate->pose.p, {1, 0.75f, 0}, 1e-6f));
  EXPECT_NEAR(crate->mass, 12.5f, 1e-3f);
  const auto ball = world.info(*world.find("ball"));
  EXPECT_FLOAT_EQ(ball->material.restitution, 0.8f);
  EXPECT_TRUE(near_vec(ball->linear_velocity, {0.5f, 0, 0}, 0));
}

TEST(WorldFile, OpenWorldFileTakesTheFilesGravity) {
  TempDir dir;
  const std::string path = dir.write("moon.json", R"({"gravity": [0, -1.62, 0]})");
  auto loaded = vw::open_world_file(path);
  ASSERT_TRUE(loaded) << loaded.error().message;
  EXPECT_TRUE(near_vec(loaded->world->def().gravity, {0, -1.62f, 0}, 1e-6f));
  // Into a world of another gravity: refused, naming the field.
  vw::World earth;
  auto r = vw::load_world_file(earth, path);
  ASSERT_FALSE(r);
  EXPECT_NE(r.error().message.find("moon.json"), std::string::npos) << r.error().message;
  EXPECT_NE(r.error().message.find("\"gravity\""), std::string::npos) << r.error().message;
}

TEST(WorldFile, SolverSettingsSetTheWorldDef) {
  TempDir dir;
  const std::string path = dir.write("solver.json", R"({"solver": {
    "substeps": 4, "solve_iterations": 2, "relax_iterations": 0, "contact_hertz": 60,
    "contact_damping": 5, "max_push_speed": 2, "restitution_threshold": 0.5,
    "sleep_time": 0.25, "sleep_linear": 0.1, "sleep_angular": 0.2, "contact_margin": 0.01,
    "max_linear_speed": 50}})");
  vw::WorldDef base;
  base.threads = 2;
  base.sleep_time = 9;  // set by the file: replaced
  auto loaded = vw::open_world_file(path, base);
  ASSERT_TRUE(loaded) << loaded.error().message;
  const vw::WorldDef& d = loaded->world->def();
  EXPECT_EQ(d.substeps, 4);
  EXPECT_EQ(d.solve_iterations, 2);
  EXPECT_EQ(d.relax_iterations, 0);
  EXPECT_FLOAT_EQ(d.contact_hertz, 60);
  EXPECT_FLOAT_EQ(d.contact_damping, 5);
  EXPECT_FLOAT_EQ(d.max_push_speed, 2);
  EXPECT_FLOAT_EQ(d.restitution_threshold, 0.5f);
  EXPECT_FLOAT_EQ(d.sleep_time, 0.25f);
  EXPECT_FLOAT_EQ(d.sleep_linear, 0.1f);
  EXPECT_FLOAT_EQ(d.sleep_angular, 0.2f);
  EXPECT_FLOAT_EQ(d.contact_margin, 0.01f);
  EXPECT_FLOAT_EQ(d.max_linear_speed, 50);
  EXPECT_EQ(d.threads, 2) << "not a world file's business: the caller's value stays";

  // Unset keys keep the caller's values.
  auto partial = vw::open_world_file(dir.write("partial.json", R"({"solver": {"substeps": 3}})"));
  ASSERT_TRUE(partial) << partial.error().message;
  EXPECT_EQ(partial->world->def().substeps, 3);
  EXPECT_FLOAT_EQ(partial->world->def().sleep_time, vw::WorldDef{}.sleep_time);

  // Into a World made with other settings: refused, naming the field.
  vw::World plain;
  auto r = vw::load_world_file(plain, path);
  ASSERT_FALSE(r);
  EXPECT_NE(r.error().message.find("field \"solver.substeps\""), std::string::npos)
      << r.error().message;
  // Into a World made from world_def(file): accepted.
  auto f = vw::read_world_file(path);
  ASSERT_TRUE(f) << f.error().message;
  vw::World matching(vw::world_def(*f));
  EXPECT_TRUE(vw::add_world_file(matching, *f)) << "world_def(file) matches the file";
}

// The settings reach the step: a box resting on a floor sleeps after the file's sleep_time.
TEST(WorldFile, SolverSleepTimeReachesTheStep) {
  TempDir dir;
  auto world_with = [&](const std::string& name, const std::string& solver) {
    return dir.write(name, R"({"solver": )" + solver + R"(,
      "meshes": {"slab": {"primitive": "box", "half_extents": [2, 0.25, 2]},
                 "crate": {"primitive": "box", "half_extents": [0.25, 0.25, 0.25]}},
      "models": [{"name": "floor", "mesh": "slab", "kind": "stationary", "pose": {"p": [0, -0.25, 0]}},
                 {"name": "crate", "mesh": "crate", "kind": "dynamic", "pose": {"p": [0, 0.25, 0]}}]})");
  };
  auto asleep_after = [](const std::string& path, int steps) {
    auto loaded = vw::open_world_file(path);
    EXPECT_TRUE(loaded) << loaded.error().message;
    if (!loaded) return false;
    for (int i = 0; i < steps; ++i) loaded->world->step(1.0f / 60.0f);
    return loaded->world->info(*loaded->world->find("crate"))->sleeping;
  };
  const std::string quick = world_with("quick.json", R"({"sleep_time": 0.1})");
  const std::string never = world_with("never.json", R"({"sleep_linear": 0})");
  EXPECT_TRUE(asleep_after(quick, 20)) << "slow for 0.1 s of 0.33 s";
  EXPECT_FALSE(asleep_after(world_with("default.json", "{}"), 20)) << "default sleep_time 0.5 s";
  EXPECT_FALSE(asleep_after(never, 120)) << "sleep_linear 0: never slow enough to sleep";
}

TEST(WorldFile, SolverErrorsNameTheFieldAndTheRange) {
  TempDir dir;
  const struct {
    std::string solver;
    std::vector<std::string> words;
  } cases[] = {
      {R"({"substep": 4})", {"field \"solver.substep\"", "unknown key", "substeps"}},
      {R"({"substeps": 0})", {"field \"solver.substeps\"", "must be in 1..64", "got 0"}},
      {R"({"substeps": 2.5})", {"field \"solver.substeps\"", "whole number"}},
      {R"({"relax_iterations": 65})", {"field \"solver.relax_iterations\"", "0..64"}},
      {R"({"sleep_linear": -1})", {"field \"solver.sleep_linear\"", "0..10", "-1"}},
      {R"({"max_linear_speed": 500})", {"field \"solver.max_linear_speed\"", "1..100"}},
      {R"({"max_push_speed": 0})", {"field \"solver.max_push_speed\"", "0.01..100"}},
      {R"({"contact_margin": "small"})", {"field \"solver.contact_margin\"", "expected a number"}},
      {R"([4])", {"field \"solver\"", "expected an object"}},
  };
  int n = 0;
  for (const auto& c : cases) {
    const std::string name = "solver" + std::to_string(++n) + ".json";
    SCOPED_TRACE(name + ": " + c.solver);
    auto f = vw::read_world_file(dir.write(name, R"({"solver": )" + c.solver + "}"));
    ASSERT_FALSE(f);
    const std::string& m = f.error().message;
    EXPECT_NE(m.find(name), std::string::npos) << m;
    for (const auto& w : c.words) EXPECT_NE(m.find(w), std::string::npos) << w << " in: " << m;
  }
}

TEST(WorldFile, ObjMeshFilesAreRelativeToTheWorldFile) {
  auto f = vw::read_world_file(kWorlds + "obj_world.json");
  ASSERT_TRUE(f) << f.error().message;
  ASSERT_EQ(f->models.size(), 3u);
  const auto* wedge = model(*f, "wedge");
  const auto* ramp = model(*f, "ramp");
  ASSERT_TRUE(wedge && ramp);
  EXPECT_EQ(f->meshes[wedge->mesh].mesh.vertices.size(), 6u);
  float max_x = 0, max_y = 0;
  for (const vw::Vec3& v : f->meshes[ramp->mesh].mesh.vertices) {
    max_x = std::max(max_x, v.x);
    max_y = std::max(max_y, v.y);
  }
  EXPECT_FLOAT_EQ(max_x, 2.0f) << "scale [2, 0.5, 1]";
  EXPECT_FLOAT_EQ(max_y, 0.5f);

  vw::World world;
  auto info = vw::add_world_file(world, *f);
  ASSERT_TRUE(info) << info.error().message;
  const auto w = world.info(*world.find("wedge"));
  EXPECT_EQ(w->kind, vw::ModelKind::Dynamic);
  EXPECT_TRUE(world.mesh_coherent(w->mesh));
  EXPECT_EQ(info->spawns.size(), 1u);
}

TEST(WorldFile, GltfSceneNodesBecomeModels) {
  auto f = vw::read_world_file(kWorlds + "gltf_world.json");
  ASSERT_TRUE(f) << f.error().message;
  std::set<std::string> names;
  for (const auto& m : f->models) names.insert(m.def.name);
  EXPECT_EQ(names, (std::set<std::string>{"ground", "crate", "crate_small", "book", "extra_ball"}));

  const auto* crate = model(*f, "crate");
  ASSERT_NE(crate, nullptr);
  EXPECT_EQ(crate->def.kind, vw::ModelKind::Dynamic);
  EXPECT_FLOAT_EQ(crate->def.material.mass, 2.0f);
  EXPECT_FLOAT_EQ(crate->def.material.restitution, 0.1f);
  EXPECT_FLOAT_EQ(crate->def.material.friction, 0.9f);
  EXPECT_EQ(crate->def.material.color, 0x0000ffffu) << "baseColorFactor of the glTF material";
  EXPECT_TRUE(same_rot(crate->def.pose.q, {kS, 0, kS, 0}));  // glTF [0, s, 0, s] = x,y,z,w
  EXPECT_TRUE(near_vec(crate->def.pose.p, {1, 0.5f, 0}, 1e-6f));

  const auto* small = model(*f, "crate_small");
  ASSERT_NE(small, nullptr);
  EXPECT_EQ(small->def.material.color, 0xff0000ffu) << "extras.color wins";
  EXPECT_FLOAT_EQ(small->def.material.density, 300);
  EXPECT_NE(small->mesh, crate->mesh) << "the scaled node has its own mesh";
  for (const vw::Vec3& v : f->meshes[small->mesh].mesh.vertices) {
    EXPECT_FLOAT_EQ(std::fabs(v.x), 0.25f);
  }
  const auto* ground = model(*f, "ground");
  ASSERT_NE(ground, nullptr);
  EXPECT_EQ(ground->def.kind, vw::ModelKind::Stationary) << "no extras: stationary";

  // The child's pose composes its parent's translation; its scale is baked into its mesh.
  const auto* book = model(*f, "book");
  ASSERT_NE(book, nullptr);
  EXPECT_TRUE(near_vec(book->def.pose.p, {0, 1, -3}, 1e-6f));
  vw::Vec3 hi(-1e30f);
  for (const vw::Vec3& v : f->meshes[book->mesh].mesh.vertices) hi = glm::max(hi, v);
  EXPECT_TRUE(near_vec(hi, {0.1f, 0.15f, 0.025f}, 1e-6f));

  ASSERT_EQ(f->spawns.size(), 1u);
  EXPECT_EQ(f->spawns[0].name, "entry");
  EXPECT_TRUE(near_vec(f->spawns[0].pose.p, {0, 1.7f, 4}, 1e-6f));

  vw::World world;
  auto info = vw::add_world_file(world, *f);
  ASSERT_TRUE(info) << info.error().message;
  EXPECT_EQ(world.model_count(), 5u);
  EXPECT_NEAR(world.info(*world.find("crate"))->mass, 2.0f, 1e-4f);
}

TEST(WorldFile, GltfBinaryExternalBuffersAndMirroredNodes) {
  TempDir dir;
  const nlohmann::json nodes = {
      {{"name", "block"},
       {"mesh", 0},
       {"translation", {0, 2, 0}},
       {"extras", {{"kind", "dynamic"}, {"velocity", {1, 0, 0}}}}},
      {{"name", "mirror"}, {"mesh", 0}, {"scale", {-1, 1, 1}}, {"translation", {3, 0.5, 0}}},
      {{"name", "tilted"},
       {"mesh", 0},
       {"matrix", {0, 0, -2, 0, 0, 2, 0, 0, 2, 0, 0, 0, 5, 1, 0, 1}}}};  // yaw 90, scale 2
  // .glb with the buffer in its BIN chunk.
  const std::string glb_path =
      dir.write("scene.glb", glb(cube_gltf(nodes, nlohmann::json::object()).dump(), cube_buffer()));
  // .gltf with an external .bin.
  dir.write("cube.bin", cube_buffer());
  dir.write("external.gltf", cube_gltf(nodes, {{"uri", "cube.bin"}}).dump());
  for (const std::string scene : {"scene.glb", "external.gltf"}) {
    SCOPED_TRACE(scene);
    const std::string path =
        dir.write("world_" + scene + ".json", R"({"gltf_scene": ")" + scene + R"("})");
    vw::World world;
    auto info = vw::load_world_file(world, path);
    ASSERT_TRUE(info) << info.error().message;
    ASSERT_EQ(world.model_count(), 3u);
    const auto block = world.info(*world.find("block"));
    EXPECT_EQ(block->kind, vw::ModelKind::Dynamic);
    EXPECT_TRUE(near_vec(block->pose.p, {0, 2, 0}, 1e-6f));
    EXPECT_TRUE(near_vec(block->linear_velocity, {1, 0, 0}, 0));
    // A mirroring node keeps outward faces: its baked mesh is still coherent, volume > 0.
    const auto mirror = world.info(*world.find("mirror"));
    auto report = vw::check_mesh(*world.mesh(mirror->mesh));
    ASSERT_TRUE(report);
    EXPECT_TRUE(report->coherent);
    ASSERT_TRUE(report->volume);
    EXPECT_GT(*report->volume, 0.0);
    // A matrix node: rotation into the pose, scale into the mesh; world vertices are M v.
    const auto tilted = world.info(*world.find("tilted"));
    EXPECT_TRUE(same_rot(tilted->pose.q, {kS, 0, kS, 0}));
    EXPECT_TRUE(near_vec(tilted->pose.p, {5, 1, 0}, 1e-6f));
    const Box b = world_box(world, *world.find("tilted"));
    EXPECT_TRUE(near_vec(b.lo, {4, 0, -1}, 1e-5f));
    EXPECT_TRUE(near_vec(b.hi, {6, 2, 1}, 1e-5f));
  }
}

// --- errors ------------------------------------------------------------------------------------

struct BrokenCase {
  const char* file;
  std::vector<const char*> words;  // the file name is always expected too
};

TEST(WorldFile, BrokenFilesNameTheFileTheModelAndTheField) {
  const BrokenCase cases[] = {
      {"bad_quat_count.json",
       {"model \"crate_2\"", "field \"pose.q\"", "expected 4 numbers, got 3"}},
      {"bad_quat_norm.json", {"model \"tilted\"", "field \"pose.q\"", "not a unit quaternion"}},
      {"zero_quat.json", {"model \"nothing\"", "field \"pose.q\"", "zero quaternion"}},
      {"unknown_key.json", {"model \"crate\"", "field \"materail\"", "unknown key"}},
      {"unknown_top_key.json", {"field \"model\"", "unknown key", "models"}},
      {"unknown_material_key.json", {"model \"crate\"", "field \"material.colour\"", "color"}},
      {"unknown_mesh.json", {"model \"box_7\"", "field \"mesh\"", "unknown mesh \"crat\""}},
      {"duplicate_model.json", {"model \"twin\"", "field \"name\"", "duplicate"}},
      {"duplicate_key.json", {"model \"crate\"", "field \"pose\"", "twice"}},
      {"missing_obj.json", {"mesh \"chair\"", "field \"file\"", "models/no_such_chair.obj"}},
      {"missing_gltf.json", {"gltf_scene", "no_such_scene.glb", "not found"}},
      {"bad_kind.json", {"model \"crate\"", "field \"kind\"", "\"dynamc\""}},
      {"missing_kind.json", {"model \"crate\"", "field \"kind\"", "missing"}},
      {"bad_color.json", {"model \"painted\"", "field \"material.color\"", "#12345"}},
      {"bad_primitive.json", {"mesh \"flat\"", "half_extents"}},
      {"unknown_primitive.json", {"mesh \"cone\"", "field \"primitive\"", "\"cone\""}},
      {"stationary_velocity.json", {"model \"statue\"", "field \"velocity\"", "stationary"}},
      {"bad_json.json", {"not valid JSON", "line 3"}},
      {"bad_spawn.json", {"spawn \"door\"", "field \"pose.p\"", "expected 3 numbers, got 2"}},
      {"bad_restitution.json", {"model \"superball\"", "field \"material.restitution\"", "0..1"}},
  };
  for (const auto& c : cases) {
    SCOPED_TRACE(c.file);
    auto f = vw::read_world_file(kWorlds + "broken/" + c.file);
    ASSERT_FALSE(f);
    const std::string& m = f.error().message;
    EXPECT_NE(m.find(c.file), std::string::npos) << m;
    for (const char* w : c.words) EXPECT_NE(m.find(w), std::string::npos) << w << " in: " << m;
  }
}

TEST(WorldFile, DynamicModelOfAnOpenMeshIsRefusedWithTheWorldsReason) {
  auto f = vw::read_world_file(kWorlds + "broken/dynamic_plane.json");
  ASSERT_TRUE(f) << "reading does not check coherence: " << f.error().message;
  vw::World world;
  auto r = vw::add_world_file(world, *f);
  ASSERT_FALSE(r);
  const std::string& m = r.error().message;
  EXPECT_NE(m.find("dynamic_plane.json: model \"flying_carpet\": "), std::string::npos) << m;
  EXPECT_NE(m.find("cannot be dynamic"), std::string::npos) << m;
  EXPECT_NE(m.find("sheet"), std::string::npos) << m;
}

TEST(WorldFile, MoreErrorsEachNamingItsField) {
  TempDir dir;
  const std::string mesh = R"("meshes": {"m": {"primitive": "box", "half_extents": [1, 1, 1]}})";
  auto model = [&](const std::string& fields) {
    return "{" + mesh + R"(, "models": [{"name": "it", "mesh": "m", )" + fields + "}]}";
  };
  const struct {
    std::string text;
    std::vector<std::string> words;
  } cases[] = {
      {model(R"("kind": "dynamic", "pose": {"q": [1, 0, 0, 0], "ypr_deg": [0, 0, 0]})"),
       {"model \"it\"", "field \"pose\"", "not both"}},
      {model(R"("kind": "dynamic", "material": {"mass": 1, "density": 2})"),
       {"model \"it\"", "field \"material\"", "not both"}},
      {model(R"("kind": "dynamic", "material": {"density": -2})"),
       {"model \"it\"", "field \"material.density\"", "greater than 0"}},
      {model(R"("kind": "dynamic", "pose": {"p": [0, "one", 0]})"),
       {"model \"it\"", "field \"pose.p[1]\"", "expected a number"}},
      {model(R"("kind": "dynamic", "pose": {"p": [0, 1, 0], "r": 1})"),
       {"model \"it\"", "field \"pose.r\"", "unknown key"}},
      {model(R"("kind": "dynamic", "velocity": [1, 2])"),
       {"model \"it\"", "field \"velocity\"", "expected 3 numbers, got 2"}},
      {R"({"models": [{"mesh": "m", "kind": "dynamic"}]})",
       {"model #1", "field \"name\"", "missing"}},
      {R"({"meshes": {"s": {"primitive": "ico_sphere", "radius": 1, "subdivisions": 1.5}}})",
       {"mesh \"s\"", "field \"subdivisions\"", "whole number"}},
      {R"({"meshes": {"s": {"primitive": "capsule", "radius": 1}}})",
       {"mesh \"s\"", "field \"half_height\"", "missing"}},
      {R"({"meshes": {"s": {"primitive": "box", "half_extents": [1, 1, 1], "radius": 1}}})",
       {"mesh \"s\"", "field \"radius\"", "unknown key"}},
      {R"({"meshes": {"s": {"radius": 1}}})", {"mesh \"s\"", "\"primitive\"", "\"file\""}},
      {R"({"gravity": [0, -9.81]})", {"field \"gravity\"", "expected 3 numbers, got 2"}},
      {R"({"version": 2})", {"field \"version\"", "version 1"}},
      {R"([1, 2])", {"top level"}},
  };
  int n = 0;
  for (const auto& c : cases) {
    const std::string name = "case" + std::to_string(++n) + ".json";
    SCOPED_TRACE(name + ": " + c.text);
    auto f = vw::read_world_file(dir.write(name, c.text));
    ASSERT_FALSE(f);
    const std::string& m = f.error().message;
    EXPECT_NE(m.find(name), std::string::npos) << m;
    for (const auto& w : c.words) EXPECT_NE(m.find(w), std::string::npos) << w << " in: " << m;
  }
}

TEST(WorldFile, NearlyUnitQuaternionsAreNormalised) {
  TempDir dir;
  const std::string path = dir.write("q.json", R"({
    "meshes": {"m": {"primitive": "box", "half_extents": [1, 1, 1]}},
    "models": [{"name": "it", "mesh": "m", "kind": "dynamic",
                "pose": {"q": [0.7075, 0, 0.7075, 0]}}]})");
  auto f = vw::read_world_file(path);
  ASSERT_TRUE(f) << f.error().message;
  EXPECT_NEAR(f->models[0].def.pose.q.norm(), 1.0f, 1e-6f);
  EXPECT_TRUE(same_rot(f->models[0].def.pose.q, {kS, 0, kS, 0}));
}

TEST(WorldFile, GltfErrorsNameTheNodeAndTheField) {
  TempDir dir;
  dir.write("cube.bin", cube_buffer());
  const struct {
    nlohmann::json nodes;
    std::vector<std::string> words;
  } cases[] = {
      {{{{"name", "chair"}, {"mesh", 0}, {"extras", {{"knd", "dynamic"}}}}},
       {"node \"chair\"", "field \"extras.knd\"", "unknown key"}},
      {{{{"name", "chair"}, {"mesh", 0}, {"extras", {{"kind", "floating"}}}}},
       {"node \"chair\"", "field \"extras.kind\"", "\"floating\""}},
      {{{{"name", "flat"}, {"mesh", 0}, {"scale", {1, 0, 1}}}}, {"node \"flat\"", "zero scale"}},
      {{{{"name", "twin"}, {"mesh", 0}}, {{"name", "twin"}, {"mesh", 0}}},
       {"node \"twin\"", "twice"}},
      {{{{"name", "bad"}, {"mesh", 0}, {"rotation", {0, 0, 0, 2}}}},
       {"node \"bad\"", "field \"rotation\"", "unit"}},
  };
  int n = 0;
  for (const auto& c : cases) {
    const std::string name = "case" + std::to_string(++n);
    SCOPED_TRACE(name);
    dir.write(name + ".gltf", cube_gltf(c.nodes, {{"uri", "cube.bin"}}).dump());
    auto f =
        vw::read_world_file(dir.write(name + ".json", R"({"gltf_scene": ")" + name + R"(.gltf"})"));
    ASSERT_FALSE(f);
    const std::string& m = f.error().message;
    EXPECT_NE(m.find(name + ".json"), std::string::npos) << m;
    EXPECT_NE(m.find("gltf_scene \"" + name + ".gltf\""), std::string::npos) << m;
    for (const auto& w : c.words) EXPECT_NE(m.find(w), std::string::npos) << w << " in: " << m;
  }
  // A buffer that is not there names its path.
  dir.write("nobin.gltf", cube_gltf({{{"name", "a"}, {"mesh", 0}}}, {{"uri", "gone.bin"}}).dump());
  auto f = vw::read_world_file(dir.write("nobin.json", R"({"gltf_scene": "nobin.gltf"})"));
  ASSERT_FALSE(f);
  EXPECT_NE(f.error().message.find("gone.bin"), std::string::npos) << f.error().message;
}

// --- scenes ------------------------------------------------------------------------------------

TEST(Scenes, SculptureIsCoherentAndNotConvex) {
  auto mesh = vw::scenes::sculpture_mesh();
  ASSERT_TRUE(mesh) << mesh.error().message;
  auto report = vw::check_mesh(*mesh);
  ASSERT_TRUE(report);
  EXPECT_TRUE(report->coherent);
  EXPECT_EQ(report->genus, 0);
  ASSERT_TRUE(report->volume);
  EXPECT_GT(*report->volume, 0.0) << "faces point outward";
  // Not convex: some vertex lies in front of some face's plane.
  bool concave = false;
  for (const vw::Triangle& t : mesh->triangles) {
    const vw::Vec3 a = mesh->vertices[t[0]], b = mesh->vertices[t[1]], c = mesh->vertices[t[2]];
    const vw::Vec3 n = glm::normalize(glm::cross(b - a, c - a));
    for (const vw::Vec3& v : mesh->vertices) concave |= glm::dot(n, v - a) > 1e-4f;
  }
  EXPECT_TRUE(concave);
}

TEST(Scenes, DefaultWorldHasFiftyMovablesOfManyShapes) {
  vw::World world;
  auto info = vw::scenes::build_default_world(world);
  ASSERT_TRUE(info) << info.error().message;
  EXPECT_EQ(info->name, "default");
  int dynamic = 0;
  std::set<std::string> meshes;
  std::set<std::string> names;
  for (vw::ModelId id : world.models()) {
    const auto m = world.info(id);
    names.insert(std::string(m->name));
    if (m->kind != vw::ModelKind::Dynamic) continue;
    ++dynamic;
    meshes.insert(std::string(world.mesh_name(m->mesh)));
  }
  EXPECT_GE(dynamic, 50);
  EXPECT_GE(meshes.size(), 5u);
  for (const char* shape :
       {"box_small", "box_medium", "box_large", "ball_small", "capsule", "torus", "sculpture"}) {
    EXPECT_TRUE(meshes.contains(shape)) << shape;
  }
  EXPECT_EQ(names.size(), world.model_count()) << "names are unique";
  for (const char* name :
       {"floor", "wall_north", "wall_south", "wall_east", "wall_west", "table_top", "shelf_board_1",
        "box_03", "ball_07", "torus", "sculpture", "capsule_01", "plank_01"}) {
    EXPECT_TRUE(world.find(name)) << name;
  }
  // The sculpture is dynamic, coherent, and not convex (mass properties from a real mesh).
  const auto sculpture = world.info(*world.find("sculpture"));
  EXPECT_EQ(sculpture->kind, vw::ModelKind::Dynamic);
  EXPECT_TRUE(world.mesh_coherent(sculpture->mesh));
  // Every distinct shape is one mesh, shared.
  EXPECT_LT(world.mesh_count(), 20u);
  EXPECT_EQ(world.info(*world.find("box_01"))->mesh.index,
            world.info(*world.find("box_02"))->mesh.index);
}

TEST(Scenes, DefaultWorldMovablesRestApartInsideTheRoom) {
  vw::World world;
  ASSERT_TRUE(vw::scenes::build_default_world(world));
  std::vector<std::pair<std::string, Box>> movables, fixed;
  for (vw::ModelId id : world.models()) {
    const auto m = world.info(id);
    (m->kind == vw::ModelKind::Stationary ? fixed : movables)
        .emplace_back(std::string(m->name), world_box(world, id));
  }
  const float room = vw::scenes::kRoomHalf;
  for (std::size_t i = 0; i < movables.size(); ++i) {
    const auto& [name, b] = movables[i];
    EXPECT_GE(b.lo.x, -room) << name;
    EXPECT_LE(b.hi.x, room) << name;
    EXPECT_GE(b.lo.z, -room) << name;
    EXPECT_LE(b.hi.z, room) << name;
    EXPECT_GE(b.lo.y, -1e-5f) << name << " is below the floor";
    EXPECT_LE(b.hi.y, vw::scenes::kWallHeight) << name;
    for (std::size_t j = i + 1; j < movables.size(); ++j) {
      EXPECT_FALSE(overlap(b, movables[j].second)) << name << " and " << movables[j].first;
    }
    for (const auto& [fixed_name, f] : fixed) {
      EXPECT_FALSE(overlap(b, f)) << name << " and " << fixed_name;
    }
  }
  // Rest-ish: everything stands on something (its bottom is at a support height).
  int on_floor = 0;
  for (const auto& [name, b] : movables) on_floor += std::fabs(b.lo.y) < 1e-4f;
  EXPECT_GE(on_floor, 30);
}

TEST(Scenes, DefaultWorldSpawnPointsLookIntoTheRoom) {
  vw::World world;
  auto info = vw::scenes::build_default_world(world);
  ASSERT_TRUE(info);
  ASSERT_GE(info->spawns.size(), 8u);
  std::set<std::string> names;
  for (const auto& s : info->spawns) {
    SCOPED_TRACE(s.name);
    names.insert(s.name);
    EXPECT_NEAR(s.pose.p.y, vw::scenes::kEyeHeight, 1e-6f);
    EXPECT_LT(std::max(std::fabs(s.pose.p.x), std::fabs(s.pose.p.z)), vw::scenes::kRoomHalf);
    const vw::Vec3 forward = s.pose.apply_direction({0, 0, -1});
    const vw::Vec3 to_centre = glm::normalize(vw::Vec3(-s.pose.p.x, 0, -s.pose.p.z));
    EXPECT_GT(glm::dot(forward, to_centre), 0.999f);
    EXPECT_NEAR(forward.y, 0.0f, 1e-6f) << "level gaze";
  }
  EXPECT_EQ(names.size(), info->spawns.size());
}

TEST(Scenes, DefaultWorldIsTheSameEveryTime) {
  vw::World a, b;
  ASSERT_TRUE(vw::scenes::build_default_world(a));
  ASSERT_TRUE(vw::scenes::build_default_world(b));
  ASSERT_EQ(a.model_count(), b.model_count());
  const auto ia = a.models(), ib = b.models();
  for (std::size_t i = 0; i < ia.size(); ++i) {
    const auto ma = a.info(ia[i]), mb = b.info(ib[i]);
    EXPECT_EQ(ma->name, mb->name);
    EXPECT_EQ(ma->pose.q, mb->pose.q);
    EXPECT_TRUE(near_vec(ma->pose.p, mb->pose.p, 0));
    EXPECT_EQ(ma->material.color, mb->material.color);
  }
  EXPECT_EQ(a.state_hash(), b.state_hash());
}

// Needs the queries (world_embree.cpp).
TEST(Scenes, DefaultWorldFloorTopIsAtZero) {
  vw::World world;
  ASSERT_TRUE(vw::scenes::build_default_world(world));
  world.commit();
  const auto hit = world.raycast({0, 5, 0}, {0, -1, 0}, 100.0f);
  ASSERT_TRUE(hit);
  EXPECT_EQ(hit->model, *world.find("floor"));
  EXPECT_NEAR(hit->point.y, 0.0f, 1e-5f);
  EXPECT_NEAR(hit->distance, 5.0f, 1e-5f);
}

TEST(Scenes, PileHasItsBodiesApartAboveTheFloor) {
  for (int bodies : {0, 100, 1000}) {
    SCOPED_TRACE(bodies);
    vw::World world;
    auto info = vw::scenes::build_pile(world, bodies, 7);
    ASSERT_TRUE(info) << info.error().message;
    std::vector<Box> boxes;
    int spheres = 0;
    for (vw::ModelId id : world.models()) {
      const auto m = world.info(id);
      if (m->kind != vw::ModelKind::Dynamic) continue;
      boxes.push_back(world_box(world, id));
      spheres += world.mesh_name(m->mesh) == "pile_ball";
      EXPECT_GT(boxes.back().lo.y, 0.1f);
      EXPECT_LT(std::max(std::fabs(boxes.back().lo.x), std::fabs(boxes.back().hi.x)),
                vw::scenes::kRoomHalf);
    }
    ASSERT_EQ(static_cast<int>(boxes.size()), bodies);
    if (bodies >= 100) {
      EXPECT_GT(spheres, bodies / 5);
      EXPECT_LT(spheres, bodies * 3 / 5);
    }
    for (std::size_t i = 0; i < boxes.size(); ++i) {
      for (std::size_t j = i + 1; j < boxes.size(); ++j) {
        ASSERT_FALSE(overlap(boxes[i], boxes[j], 0)) << i << " and " << j;
      }
    }
  }
  vw::World a, b, c;
  ASSERT_TRUE(vw::scenes::build_pile(a, 50, 1));
  ASSERT_TRUE(vw::scenes::build_pile(b, 50, 1));
  ASSERT_TRUE(vw::scenes::build_pile(c, 50, 2));
  EXPECT_EQ(a.state_hash(), b.state_hash());
  EXPECT_NE(a.state_hash(), c.state_hash()) << "the seed changes the pile";
}

TEST(Scenes, PileOfFiveThousandForTheBenchmarks) {
  vw::World world;
  ASSERT_TRUE(vw::scenes::build_pile(world, 5000, 1));
  std::size_t dynamic = 0;
  float top = 0;
  for (vw::ModelId id : world.models()) {
    const auto m = world.info(id);
    if (m->kind != vw::ModelKind::Dynamic) continue;
    ++dynamic;
    top = std::max(top, m->pose.p.y);
  }
  EXPECT_EQ(dynamic, 5000u);
  const Box wall = world_box(world, *world.find("wall_north"));
  EXPECT_GT(wall.hi.y, top + 0.5f) << "the walls hold the whole grid";
}

TEST(Scenes, PusherGridIsNineHundredCubesAndAPusher) {
  vw::World world;
  auto info = vw::scenes::build_pusher_grid(world);
  ASSERT_TRUE(info) << info.error().message;
  int dynamic = 0, kinematic = 0;
  for (vw::ModelId id : world.models()) {
    const auto m = world.info(id);
    dynamic += m->kind == vw::ModelKind::Dynamic;
    kinematic += m->kind == vw::ModelKind::Kinematic;
    if (m->kind == vw::ModelKind::Dynamic) {
      EXPECT_NEAR(world_box(world, id).lo.y, 0.0f, 1e-6f) << m->name << " rests on the floor";
    }
  }
  EXPECT_EQ(dynamic, 900);
  EXPECT_EQ(kinematic, 1);
  const auto pusher = world.info(*world.find("pusher"));
  EXPECT_EQ(pusher->kind, vw::ModelKind::Kinematic);
  EXPECT_GE(info->spawns.size(), 8u);
}

TEST(Scenes, StackBoxesRestExactlyOnEachOther) {
  vw::World world;
  auto info = vw::scenes::build_stack(world, 6);
  ASSERT_TRUE(info) << info.error().message;
  const float h = vw::scenes::kStackBoxHalf;
  for (int i = 0; i < 6; ++i) {
    char name[16];
    std::snprintf(name, sizeof name, "box_%02d", i);
    auto id = world.find(name);
    ASSERT_TRUE(id) << name;
    const Box b = world_box(world, *id);
    EXPECT_FLOAT_EQ(b.lo.y, 2 * h * static_cast<float>(i)) << name;
    EXPECT_FLOAT_EQ(b.hi.y, 2 * h * static_cast<float>(i + 1)) << name;
  }
  EXPECT_FALSE(vw::scenes::build_stack(world, 0));
  vw::World other;
  EXPECT_FALSE(vw::scenes::build_pile(other, -1, 0));
}

// Needs step() (dynamics.cpp): the default world is at rest when it starts.
TEST(Scenes, DefaultWorldStartsAtRest) {
  vw::World world;
  ASSERT_TRUE(vw::scenes::build_default_world(world));
  std::vector<std::pair<vw::ModelId, vw::Vec3>> start;
  for (vw::ModelId id : world.models()) {
    const auto m = world.info(id);
    if (m->kind == vw::ModelKind::Dynamic) start.emplace_back(id, m->pose.p);
  }
  for (int t = 0; t < 120; ++t) world.step(1.0f / 60);
  for (const auto& [id, p] : start) {
    const auto m = world.info(id);
    EXPECT_LT(glm::length(m->pose.p - p), 0.05f) << m->name << " moved at rest";
  }
}

// Needs step(): the pile falls onto the floor and stays in the room.
TEST(Scenes, PileFallsAndStaysInTheRoom) {
  vw::World world;
  ASSERT_TRUE(vw::scenes::build_pile(world, 600, 3));
  std::vector<std::pair<vw::ModelId, float>> start;
  for (vw::ModelId id : world.models()) {
    const auto m = world.info(id);
    if (m->kind == vw::ModelKind::Dynamic) start.emplace_back(id, m->pose.p.y);
  }
  for (int t = 0; t < 180; ++t) world.step(1.0f / 60);
  const float room = vw::scenes::kRoomHalf;
  for (const auto& [id, y0] : start) {
    const auto m = world.info(id);
    const Box b = world_box(world, id);
    EXPECT_LT(m->pose.p.y, y0 - 0.1f) << m->name << " should have fallen";
    EXPECT_GT(b.lo.y, -0.01f) << m->name << " sank into the floor";
    EXPECT_LT(std::max(std::fabs(m->pose.p.x), std::fabs(m->pose.p.z)), room) << m->name;
  }
}
