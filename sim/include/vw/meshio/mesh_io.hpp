#pragma once
// Model files into indexed meshes (section 3.1). A malformed file is an error value naming the
// file and what is wrong (and the OBJ line or the glTF accessor), never a crash.

#include <array>
#include <optional>
#include <string>
#include <vector>

#include <glm/mat4x4.hpp>

#include "vw/geometry/mesh.hpp"
#include "vw/geometry/types.hpp"

namespace vw {

// Wavefront OBJ: `v x y z [w]`, `f` with v, v/vt, v//vn or v/vt/vn corners, negative (relative)
// indices, polygons fan-triangulated; comments, vt, vn, o, g, usemtl, mtllib, s, l, p ignored.
// Positions keep the file's indexing (OBJ already shares vertices).
Result<Mesh> load_obj(const std::string& path);

// glTF 2.0 (.gltf with embedded or external buffers, or .glb): every mesh of the default scene
// (or of all root nodes if there is no scene) with node transforms applied; TRIANGLES,
// TRIANGLE_STRIP and TRIANGLE_FAN primitives (others skipped); float VEC3 POSITION; u8/u16/u32
// or no indices. Exactly equal positions are welded, since exporters split vertices along
// normal and UV seams and a coherent model needs them shared.
Result<Mesh> load_gltf(const std::string& path);

// The same glTF file node by node (world files make each node with a mesh a model). The checks
// and errors are load_gltf's; node rotations must be unit quaternions (within 1e-3, then
// normalised), and files that require extensions are refused.
struct GltfMesh {
  int index = 0;     // in the file's "meshes"
  std::string name;  // the file's, may be empty
  Mesh mesh;         // in the mesh's own frame; exactly equal positions welded, as load_gltf
  // RGBA baseColorFactor of the first primitive that has a material (glTF's default is white).
  std::optional<std::array<float, 4>> base_color;
};
struct GltfNode {
  int index = 0;            // in the file's "nodes"
  std::string name;         // the file's, may be empty
  glm::dmat4 world{1.0};    // node to scene: the node's and all its parents' transforms
  int mesh = -1;            // into GltfScene::meshes, or -1
  std::string extras_json;  // the node's "extras" as JSON text, empty when it has none
};
struct GltfScene {
  // The nodes of the default scene (or scene 0, or all root nodes), parents before children;
  // empty when the file has no nodes, and then `meshes` holds every mesh of the file.
  std::vector<GltfNode> nodes;
  std::vector<GltfMesh> meshes;  // those the nodes use, each read once
};
Result<GltfScene> read_gltf_scene(const std::string& path);

// By extension, case-insensitive: .obj, .gltf, .glb.
Result<Mesh> load_mesh(const std::string& path);

// Writes `v` and `f` lines (1-based), floats with 9 significant digits so they read back exactly.
Result<void> save_obj(const Mesh& mesh, const std::string& path);

}  // namespace vw
