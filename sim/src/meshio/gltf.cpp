// The packaged libtinygltf.so already contains the implementation (with stb_image), so no
// TINYGLTF_IMPLEMENTATION here; and no TINYGLTF_NO_STB_IMAGE either, which would change the inline
// constructor's defaults against the library's. Images are skipped by a no-op loader instead.
#include <tiny_gltf.h>

#include <algorithm>
#include <array>
#include <bit>
#include <cctype>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <exception>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <limits>
#include <string>
#include <unordered_map>
#include <vector>

#include <glm/mat4x4.hpp>
#include <glm/matrix.hpp>
#include <glm/vec4.hpp>

#include "vw/meshio/mesh_io.hpp"

namespace vw {

namespace {

// A mesh server has no use for textures; decoding untrusted images is also a risk.
bool skip_image(tinygltf::Image*, const int, std::string*, std::string*, int, int,
                const unsigned char*, int, void*) {
  return true;
}

std::string trimmed(std::string s) {
  while (!s.empty() && (s.back() == '\n' || s.back() == '\r' || s.back() == ' ')) s.pop_back();
  return s;
}

// Exact position equality, with -0 and +0 the same point.
struct PositionKey {
  std::array<std::uint32_t, 3> bits;
  bool operator==(const PositionKey&) const = default;
};
struct PositionHash {
  std::size_t operator()(const PositionKey& k) const {
    std::uint64_t h = 1469598103934665603ull;
    for (std::uint32_t b : k.bits) h = (h ^ b) * 1099511628211ull;
    return static_cast<std::size_t>(h ^ (h >> 29));
  }
};
constexpr std::size_t kMaxTriangles = std::size_t{1} << 28;

PositionKey key_of(const Vec3& p) {
  auto bits = [](float x) { return std::bit_cast<std::uint32_t>(x == 0.0f ? 0.0f : x); };
  return {{bits(p.x), bits(p.y), bits(p.z)}};
}

constexpr double kUnitTolerance = 1e-3;  // node rotations this close to unit are normalised

class GltfReader {
 public:
  GltfReader(const std::string& path, const tinygltf::Model& model) : path_(path), model_(model) {}

  Result<GltfScene> read() {
    if (!model_.extensionsRequired.empty()) {
      std::string names;
      for (const auto& e : model_.extensionsRequired) names += (names.empty() ? "" : ", ") + e;
      return fail(path_ + ": requires glTF extensions that are not supported: " + names);
    }
    std::vector<int> roots;
    const auto& scenes = model_.scenes;
    if (!scenes.empty()) {
      const int s = model_.defaultScene >= 0 && model_.defaultScene < int(scenes.size())
                        ? model_.defaultScene
                        : 0;
      roots = scenes[std::size_t(s)].nodes;
    } else {
      // No scene: every node that is nobody's child.
      std::vector<std::uint8_t> child(model_.nodes.size(), 0);
      for (const auto& n : model_.nodes) {
        for (int c : n.children) {
          if (c >= 0 && std::size_t(c) < child.size()) child[std::size_t(c)] = 1;
        }
      }
      for (std::size_t i = 0; i < child.size(); ++i) {
        if (!child[i]) roots.push_back(int(i));
      }
    }
    if (model_.nodes.empty()) {
      for (std::size_t m = 0; m < model_.meshes.size(); ++m) {
        if (auto ok = use_mesh(int(m)); !ok) return std::unexpected(ok.error());
      }
    } else if (auto ok = walk(roots); !ok) {
      return std::unexpected(ok.error());
    }
    return std::move(scene_);
  }

 private:
  Result<void> error(const std::string& what) { return fail(path_ + ": " + what); }

  std::string node_label(int index) const {
    const std::string& name = model_.nodes[std::size_t(index)].name;
    return name.empty() ? "node " + std::to_string(index) : "node \"" + name + "\"";
  }

  Result<void> walk(const std::vector<int>& roots) {
    std::vector<std::uint8_t> seen(model_.nodes.size(), 0);
    std::vector<std::pair<int, glm::dmat4>> stack;
    for (auto it = roots.rbegin(); it != roots.rend(); ++it)
      stack.emplace_back(*it, glm::dmat4(1.0));
    while (!stack.empty()) {
      auto [index, parent] = stack.back();
      stack.pop_back();
      if (index < 0 || std::size_t(index) >= model_.nodes.size()) {
        return error("node " + std::to_string(index) + " does not exist (" +
                     std::to_string(model_.nodes.size()) + " nodes)");
      }
      if (seen[std::size_t(index)]) {
        return error(node_label(index) + " is reached twice: nodes must form a tree");
      }
      seen[std::size_t(index)] = 1;
      const tinygltf::Node& node = model_.nodes[std::size_t(index)];
      auto local = local_transform(node, index);
      if (!local) return std::unexpected(local.error());
      GltfNode out;
      out.index = index;
      out.name = node.name;
      out.world = parent * *local;
      out.extras_json = node.extras_json_string;
      if (node.mesh >= 0) {
        auto slot = use_mesh(node.mesh);
        if (!slot) return std::unexpected(slot.error());
        out.mesh = *slot;
      }
      for (auto it = node.children.rbegin(); it != node.children.rend(); ++it) {
        stack.emplace_back(*it, out.world);
      }
      scene_.nodes.push_back(std::move(out));
    }
    return {};
  }

  Result<glm::dmat4> local_transform(const tinygltf::Node& node, int index) {
    const std::string name = node_label(index);
    auto bad = [&](const char* field, const std::string& what) {
      return fail(path_ + ": " + name + ": field \"" + field + "\": " + what);
    };
    if (!node.matrix.empty()) {
      if (node.matrix.size() != 16) return bad("matrix", "needs 16 numbers");
      glm::dmat4 m(1.0);
      for (int c = 0; c < 4; ++c) {
        for (int r = 0; r < 4; ++r) m[c][r] = node.matrix[std::size_t(c * 4 + r)];  // column-major
      }
      return m;
    }
    if (!node.translation.empty() && node.translation.size() != 3) {
      return bad("translation", "needs 3 numbers");
    }
    if (!node.rotation.empty() && node.rotation.size() != 4) {
      return bad("rotation", "needs 4 numbers (x, y, z, w)");
    }
    if (!node.scale.empty() && node.scale.size() != 3) return bad("scale", "needs 3 numbers");
    glm::dmat4 t(1.0), r(1.0), s(1.0);
    if (!node.translation.empty()) {
      t[3] = glm::dvec4(node.translation[0], node.translation[1], node.translation[2], 1.0);
    }
    if (!node.rotation.empty()) {
      // glTF stores the unit quaternion as (x, y, z, w); rotation matrix of (3.43) in the book.
      double x = node.rotation[0], y = node.rotation[1], z = node.rotation[2], w = node.rotation[3];
      const double n = std::sqrt(x * x + y * y + z * z + w * w);
      if (!std::isfinite(n) || !(std::fabs(n - 1) <= kUnitTolerance)) {
        char norm[32];
        std::snprintf(norm, sizeof norm, "%.6g", n);
        return bad("rotation", std::string("not a unit quaternion (norm ") + norm +
                                   "); give (x, y, z, w) of length 1");
      }
      x /= n;
      y /= n;
      z /= n;
      w /= n;
      r[0] = glm::dvec4(1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y), 0);
      r[1] = glm::dvec4(2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x), 0);
      r[2] = glm::dvec4(2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y), 0);
    }
    if (!node.scale.empty()) {
      s[0][0] = node.scale[0];
      s[1][1] = node.scale[1];
      s[2][2] = node.scale[2];
    }
    return t * r * s;
  }

  // Checks an accessor against its buffer view and buffer; returns the first element and stride.
  struct Span {
    const unsigned char* data = nullptr;
    std::size_t stride = 0;
    std::size_t count = 0;
  };
  Result<Span> view(int index, const std::string& role, int type, std::size_t element_size) {
    const std::string name = "accessor " + std::to_string(index) + " (" + role + ")";
    if (index < 0 || std::size_t(index) >= model_.accessors.size()) {
      return fail(path_ + ": " + name + " does not exist (" +
                  std::to_string(model_.accessors.size()) + " accessors)");
    }
    const tinygltf::Accessor& a = model_.accessors[std::size_t(index)];
    if (a.sparse.isSparse)
      return fail(path_ + ": " + name + ": sparse accessors are not supported");
    if (a.type != type) {
      return fail(path_ + ": " + name + ": type must be " +
                  (type == TINYGLTF_TYPE_VEC3 ? "VEC3" : "SCALAR"));
    }
    if (a.count == 0) return fail(path_ + ": " + name + ": count is 0");
    if (a.bufferView < 0 || std::size_t(a.bufferView) >= model_.bufferViews.size()) {
      return fail(path_ + ": " + name + ": bufferView " + std::to_string(a.bufferView) +
                  " does not exist (accessors without data are not supported)");
    }
    const tinygltf::BufferView& bv = model_.bufferViews[std::size_t(a.bufferView)];
    if (bv.buffer < 0 || std::size_t(bv.buffer) >= model_.buffers.size()) {
      return fail(path_ + ": " + name + ": buffer " + std::to_string(bv.buffer) +
                  " of bufferView " + std::to_string(a.bufferView) + " does not exist");
    }
    const auto& data = model_.buffers[std::size_t(bv.buffer)].data;
    if (bv.byteOffset > data.size() || bv.byteLength > data.size() - bv.byteOffset) {
      return fail(path_ + ": " + name + ": bufferView " + std::to_string(a.bufferView) +
                  " (offset " + std::to_string(bv.byteOffset) + ", length " +
                  std::to_string(bv.byteLength) + ") runs past the end of buffer " +
                  std::to_string(bv.buffer) + " (" + std::to_string(data.size()) + " bytes)");
    }
    const std::size_t stride = bv.byteStride == 0 ? element_size : bv.byteStride;
    if (stride < element_size) {
      return fail(path_ + ": " + name + ": byteStride " + std::to_string(stride) +
                  " is smaller than the element size " + std::to_string(element_size));
    }
    // Overflow-safe: offset + stride * (count - 1) + element_size <= byteLength.
    const std::size_t room = bv.byteLength;
    if (a.byteOffset > room || element_size > room - a.byteOffset ||
        (a.count - 1) > (room - a.byteOffset - element_size) / stride) {
      return fail(path_ + ": " + name + ": " + std::to_string(a.count) + " elements from byte " +
                  std::to_string(a.byteOffset) + " run past the end of bufferView " +
                  std::to_string(a.bufferView) + " (" + std::to_string(room) + " bytes)");
    }
    return Span{data.data() + bv.byteOffset + a.byteOffset, stride, a.count};
  }

  // The slot in scene_.meshes of the file's mesh `mesh_index`, read on first use.
  Result<int> use_mesh(int mesh_index) {
    if (mesh_index < 0 || std::size_t(mesh_index) >= model_.meshes.size()) {
      return fail(path_ + ": mesh " + std::to_string(mesh_index) + " does not exist (" +
                  std::to_string(model_.meshes.size()) + " meshes)");
    }
    if (auto it = slot_.find(mesh_index); it != slot_.end()) return it->second;
    auto mesh = read_mesh(mesh_index);
    if (!mesh) return std::unexpected(mesh.error());
    const int slot = static_cast<int>(scene_.meshes.size());
    slot_.emplace(mesh_index, slot);
    scene_.meshes.push_back(std::move(*mesh));
    return slot;
  }

  Result<GltfMesh> read_mesh(int mesh_index) {
    const tinygltf::Mesh& gm = model_.meshes[std::size_t(mesh_index)];
    GltfMesh out;
    out.index = mesh_index;
    out.name = gm.name;
    Mesh& mesh = out.mesh;
    std::unordered_map<PositionKey, std::uint32_t, PositionHash> weld;
    for (std::size_t p = 0; p < gm.primitives.size(); ++p) {
      const tinygltf::Primitive& prim = gm.primitives[p];
      const std::string where =
          "mesh " + std::to_string(mesh_index) + " primitive " + std::to_string(p);
      const int mode = prim.mode < 0 ? TINYGLTF_MODE_TRIANGLES : prim.mode;
      if (mode != TINYGLTF_MODE_TRIANGLES && mode != TINYGLTF_MODE_TRIANGLE_STRIP &&
          mode != TINYGLTF_MODE_TRIANGLE_FAN) {
        continue;  // points and lines bound no surface
      }
      const auto pos = prim.attributes.find("POSITION");
      if (pos == prim.attributes.end())
        return fail(path_ + ": " + where + " has no POSITION attribute");
      const std::string pos_role = "POSITION of " + where;
      if (pos->second >= 0 && std::size_t(pos->second) < model_.accessors.size() &&
          model_.accessors[std::size_t(pos->second)].componentType !=
              TINYGLTF_COMPONENT_TYPE_FLOAT) {
        return fail(path_ + ": accessor " + std::to_string(pos->second) + " (" + pos_role +
                    "): componentType must be FLOAT (5126), got " +
                    std::to_string(model_.accessors[std::size_t(pos->second)].componentType));
      }
      auto positions = view(pos->second, pos_role, TINYGLTF_TYPE_VEC3, 12);
      if (!positions) return std::unexpected(positions.error());

      // Positions welded by exact equality into the mesh's shared vertex array.
      std::vector<std::uint32_t> remap(positions->count);
      for (std::size_t i = 0; i < positions->count; ++i) {
        float xyz[3];
        std::memcpy(xyz, positions->data + i * positions->stride, sizeof xyz);
        const Vec3 v(xyz[0], xyz[1], xyz[2]);
        if (!std::isfinite(v.x) || !std::isfinite(v.y) || !std::isfinite(v.z)) {
          return fail(path_ + ": accessor " + std::to_string(pos->second) + " (" + pos_role +
                      "): element " + std::to_string(i) + " is not a finite position");
        }
        auto [it, inserted] =
            weld.try_emplace(key_of(v), static_cast<std::uint32_t>(mesh.vertices.size()));
        if (inserted) mesh.vertices.push_back(v);
        remap[i] = it->second;
      }

      std::vector<std::uint32_t> indices;
      if (prim.indices >= 0) {
        const std::string role = "indices of " + where;
        const std::string name = "accessor " + std::to_string(prim.indices) + " (" + role + ")";
        if (std::size_t(prim.indices) >= model_.accessors.size()) {
          return fail(path_ + ": " + name + " does not exist");
        }
        const int ct = model_.accessors[std::size_t(prim.indices)].componentType;
        const std::size_t size = ct == TINYGLTF_COMPONENT_TYPE_UNSIGNED_BYTE    ? 1
                                 : ct == TINYGLTF_COMPONENT_TYPE_UNSIGNED_SHORT ? 2
                                 : ct == TINYGLTF_COMPONENT_TYPE_UNSIGNED_INT   ? 4
                                                                                : 0;
        if (size == 0) {
          return fail(path_ + ": " + name +
                      ": componentType must be UNSIGNED_BYTE, UNSIGNED_SHORT or " +
                      "UNSIGNED_INT (5121, 5123, 5125), got " + std::to_string(ct));
        }
        auto span = view(prim.indices, role, TINYGLTF_TYPE_SCALAR, size);
        if (!span) return std::unexpected(span.error());
        indices.resize(span->count);
        for (std::size_t i = 0; i < span->count; ++i) {
          const unsigned char* e = span->data + i * span->stride;
          std::uint32_t value = 0;
          if (size == 1) {
            value = e[0];
          } else if (size == 2) {
            std::uint16_t v16;
            std::memcpy(&v16, e, 2);
            value = v16;
          } else {
            std::memcpy(&value, e, 4);
          }
          if (value >= positions->count) {
            return fail(path_ + ": " + name + ": element " + std::to_string(i) + " is " +
                        std::to_string(value) + " but POSITION has only " +
                        std::to_string(positions->count) + " elements");
          }
          indices[i] = value;
        }
      } else {
        indices.resize(positions->count);
        for (std::size_t i = 0; i < indices.size(); ++i) indices[i] = static_cast<std::uint32_t>(i);
      }

      auto emit = [&](std::uint32_t a, std::uint32_t b, std::uint32_t c) {
        mesh.triangles.push_back({remap[a], remap[b], remap[c]});
      };
      const std::size_t n = indices.size();
      if (mode == TINYGLTF_MODE_TRIANGLES) {
        if (n % 3 != 0) {
          return fail(path_ + ": " + where + ": TRIANGLES needs a multiple of 3 vertices, got " +
                      std::to_string(n));
        }
        for (std::size_t i = 0; i + 2 < n; i += 3) emit(indices[i], indices[i + 1], indices[i + 2]);
      } else if (mode == TINYGLTF_MODE_TRIANGLE_STRIP) {
        // Every other strip triangle is reversed so all keep the first one's winding.
        for (std::size_t i = 0; i + 2 < n; ++i) {
          if (i % 2 == 0) {
            emit(indices[i], indices[i + 1], indices[i + 2]);
          } else {
            emit(indices[i + 1], indices[i], indices[i + 2]);
          }
        }
      } else {
        for (std::size_t i = 1; i + 1 < n; ++i) emit(indices[0], indices[i], indices[i + 1]);
      }
      if (mesh.triangles.size() > kMaxTriangles) {
        return fail(path_ + ": mesh " + std::to_string(mesh_index) + ": more than 2^28 triangles");
      }
      if (!out.base_color && prim.material >= 0 &&
          std::size_t(prim.material) < model_.materials.size()) {
        const auto& f =
            model_.materials[std::size_t(prim.material)].pbrMetallicRoughness.baseColorFactor;
        if (f.size() == 4) {
          out.base_color = std::array<float, 4>{float(f[0]), float(f[1]), float(f[2]), float(f[3])};
        }
      }
    }
    return out;
  }

  const std::string& path_;
  const tinygltf::Model& model_;
  GltfScene scene_;
  std::unordered_map<int, int> slot_;  // file mesh index -> scene_.meshes
};

// Every node's mesh in scene coordinates, merged into one, welded again across nodes.
Result<Mesh> merge(const std::string& path, const GltfScene& scene) {
  Mesh out;
  std::unordered_map<PositionKey, std::uint32_t, PositionHash> weld;
  auto add = [&](const Mesh& mesh, const glm::dmat4& world) -> Result<void> {
    // A mirroring transform turns counter-clockwise into clockwise; glTF says flip back.
    const bool flip = glm::determinant(glm::dmat3(world)) < 0;
    std::vector<std::uint32_t> remap(mesh.vertices.size());
    for (std::size_t i = 0; i < mesh.vertices.size(); ++i) {
      const Vec3& p = mesh.vertices[i];
      const glm::dvec4 w = world * glm::dvec4(p.x, p.y, p.z, 1.0);
      const Vec3 v(static_cast<float>(w.x), static_cast<float>(w.y), static_cast<float>(w.z));
      if (!std::isfinite(v.x) || !std::isfinite(v.y) || !std::isfinite(v.z)) {
        return fail(path + ": a node transform takes a position out of the finite range");
      }
      auto [it, inserted] =
          weld.try_emplace(key_of(v), static_cast<std::uint32_t>(out.vertices.size()));
      if (inserted) out.vertices.push_back(v);
      remap[i] = it->second;
    }
    for (const Triangle& t : mesh.triangles) {
      out.triangles.push_back(flip ? Triangle{remap[t[0]], remap[t[2]], remap[t[1]]}
                                   : Triangle{remap[t[0]], remap[t[1]], remap[t[2]]});
    }
    if (out.triangles.size() > kMaxTriangles) return fail(path + ": more than 2^28 triangles");
    return {};
  };
  if (scene.nodes.empty()) {
    for (const GltfMesh& m : scene.meshes) {
      if (auto ok = add(m.mesh, glm::dmat4(1.0)); !ok) return std::unexpected(ok.error());
    }
  }
  for (const GltfNode& n : scene.nodes) {
    if (n.mesh < 0) continue;
    if (auto ok = add(scene.meshes[std::size_t(n.mesh)].mesh, n.world); !ok) {
      return std::unexpected(ok.error());
    }
  }
  if (out.triangles.empty()) {
    return fail(path + ": no triangles (no mesh with TRIANGLES, TRIANGLE_STRIP or " +
                "TRIANGLE_FAN primitives in the scene)");
  }
  if (auto ok = validate_mesh(out); !ok) return fail(path + ": " + ok.error().message);
  return out;
}

std::string lower_extension(const std::string& path) {
  std::string ext = std::filesystem::path(path).extension().string();
  std::transform(ext.begin(), ext.end(), ext.begin(),
                 [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  return ext;
}

}  // namespace

Result<GltfScene> read_gltf_scene(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return fail("cannot open '" + path + "': " + std::strerror(errno));
  std::vector<unsigned char> bytes((std::istreambuf_iterator<char>(in)),
                                   std::istreambuf_iterator<char>());
  if (in.bad()) return fail("cannot read '" + path + "': " + std::strerror(errno));
  if (bytes.size() > std::numeric_limits<unsigned int>::max()) {
    return fail(path + ": file too large for the glTF reader (4 GiB limit)");
  }
  if (bytes.empty()) return fail(path + ": the file is empty");

  tinygltf::TinyGLTF loader;
  loader.SetImageLoader(&skip_image, nullptr);
  loader.SetStoreOriginalJSONForExtrasAndExtensions(true);  // node extras for world files
  tinygltf::Model model;
  std::string err, warn;
  const std::string base_dir = std::filesystem::path(path).parent_path().string();
  const bool binary = bytes.size() >= 4 && std::memcmp(bytes.data(), "glTF", 4) == 0;
  bool ok = false;
  try {
    const auto size = static_cast<unsigned int>(bytes.size());
    ok = binary ? loader.LoadBinaryFromMemory(&model, &err, &warn, bytes.data(), size, base_dir)
                : loader.LoadASCIIFromString(&model, &err, &warn,
                                             reinterpret_cast<const char*>(bytes.data()), size,
                                             base_dir);
  } catch (const std::exception& e) {
    return fail(path + ": not a valid glTF file: " + e.what());
  }
  if (!ok) {
    err = trimmed(err);
    return fail(path + ": not a valid glTF file" + (err.empty() ? "" : ": " + err));
  }
  return GltfReader(path, model).read();
}

Result<Mesh> load_gltf(const std::string& path) {
  auto scene = read_gltf_scene(path);
  if (!scene) return std::unexpected(scene.error());
  return merge(path, *scene);
}

Result<Mesh> load_mesh(const std::string& path) {
  const std::string ext = lower_extension(path);
  if (ext == ".obj") return load_obj(path);
  if (ext == ".gltf" || ext == ".glb") return load_gltf(path);
  return fail(path + ": unknown mesh format '" + ext + "' (expected .obj, .gltf or .glb)");
}

}  // namespace vw
