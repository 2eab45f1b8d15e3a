#pragma once
// Model files into indexed meshes (section 3.1). A malformed file is an error value naming the
// file and what is wrong (and the OBJ line or the glTF accessor), never a crash.

#include <string>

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

// By extension, case-insensitive: .obj, .gltf, .glb.
Result<Mesh> load_mesh(const std::string& path);

// Writes `v` and `f` lines (1-based), floats with 9 significant digits so they read back exactly.
Result<void> save_obj(const Mesh& mesh, const std::string& path);

}  // namespace vw
