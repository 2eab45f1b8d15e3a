#pragma once
// World files (docs/WORLD_FORMAT.md, docs/world.schema.json): JSON naming meshes (primitives or
// OBJ/glTF files), models with kinds, poses and materials, spawn points, and optionally a whole
// glTF scene. Every error names the file, the model (or mesh, spawn, node) and the field.

#include <cstddef>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "vw/geometry/mesh.hpp"
#include "vw/geometry/types.hpp"
#include "vw/world/scenes.hpp"
#include "vw/world/world.hpp"

namespace vw {

// A world file read and checked, not yet in a World (reading needs no World, so tools can
// validate a file, and the caller can create the World with the file's gravity).
struct WorldFile {
  struct MeshEntry {
    std::string name;  // unique; glTF meshes are named "<file>:<mesh or node>"
    Mesh mesh;
    ShapeKind shape = ShapeKind::Auto;
  };
  struct ModelEntry {
    ModelDef def;        // def.mesh is set when added to a World
    std::size_t mesh;    // index into meshes
    std::string origin;  // for errors: `world.json: model "crate"`
  };
  // "solver": the WorldDef fields the file sets (unset ones keep the caller's values).
  struct Solver {
    std::optional<int> substeps, solve_iterations, relax_iterations;
    std::optional<float> contact_hertz, contact_damping, max_push_speed, restitution_threshold,
        sleep_time, sleep_linear, sleep_angular, contact_margin, max_linear_speed;
  };
  std::string path;
  std::string name;  // "name" in the file, else the file's stem
  std::optional<Vec3> gravity;
  Solver solver;
  std::vector<MeshEntry> meshes;  // only those used by a model
  std::vector<ModelEntry> models;
  std::vector<scenes::SpawnPoint> spawns;
};

// Parses and checks the file and every mesh it names (loading OBJ and glTF files relative to
// the world file). Does not check coherence: World::add_model does, for dynamic models.
Result<WorldFile> read_world_file(const std::string& path);

// Adds the meshes and models to `world`. The file's gravity and solver settings, if any, must
// equal the world's (create the World from world_def(file) or use open_world_file). On error the
// world may hold part of the file: discard it.
Result<scenes::SceneInfo> add_world_file(World& world, const WorldFile& file);

// read_world_file + add_world_file.
Result<scenes::SceneInfo> load_world_file(World& world, const std::string& path);

// `base` with the file's gravity and solver settings, where the file gives them.
WorldDef world_def(const WorldFile& file, WorldDef base = {});

// A new World with the file's gravity and solver settings, holding the file's models.
struct LoadedWorld {
  std::unique_ptr<World> world;
  scenes::SceneInfo info;
};
Result<LoadedWorld> open_world_file(const std::string& path, const WorldDef& base = {});

}  // namespace vw
