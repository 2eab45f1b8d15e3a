#include "vw/world/world_file.hpp"

#include <algorithm>
#include <array>
#include <bit>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <initializer_list>
#include <iterator>
#include <limits>
#include <map>
#include <optional>
#include <set>
#include <unordered_map>
#include <utility>

#include <glm/mat3x3.hpp>
#include <glm/mat4x4.hpp>
#include <glm/matrix.hpp>
#include <nlohmann/json.hpp>

#include "vw/geometry/primitives.hpp"
#include "vw/geometry/quaternion.hpp"
#include "vw/geometry/rotation.hpp"
#include "vw/meshio/mesh_io.hpp"

namespace vw {
namespace {

namespace fs = std::filesystem;
using Json = nlohmann::ordered_json;

constexpr int kFormatVersion = 1;
constexpr float kUnitTolerance = 1e-3f;  // quaternions this close to unit are normalised

// ---------------------------------------------------------------------------------------------
// Reading files and JSON.

Result<std::string> read_bytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) {
    std::error_code ec;
    if (!fs::exists(path, ec)) return fail(path + ": file not found");
    return fail(path + ": cannot be opened for reading");
  }
  return std::string(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
}

std::string strip_json_exception(const std::string& what) {
  // "[json.exception.parse_error.101] parse error at line 3, ..." -> "parse error at line 3, ..."
  const auto close = what.find("] ");
  return close == std::string::npos ? what : what.substr(close + 2);
}

// nlohmann keeps the last of two equal keys silently; a typo'd duplicate must be an error. The
// error climbs out to the nearest object with a "name" (a model or spawn) or to a mesh, to say
// where it is, as every other error does.
Result<Json> parse_json(const std::string& path, const std::string& text) {
  struct Frame {
    bool object = false;
    std::set<std::string> keys;
    std::string key;  // the key being read in this object
  };
  std::vector<Frame> frames;
  std::optional<std::string> pending;  // field path of the duplicate below frame pending_depth
  std::size_t pending_depth = 0;
  std::string error;
  auto watch = [&](int, Json::parse_event_t event, Json& parsed) {
    using E = Json::parse_event_t;
    if (event == E::object_start || event == E::array_start) {
      frames.push_back({event == E::object_start, {}, {}});
    } else if (event == E::key && !frames.empty()) {
      Frame& top = frames.back();
      top.key = parsed.get<std::string>();
      if (!top.keys.insert(top.key).second && !pending && error.empty()) {
        pending = top.key;
        pending_depth = frames.size();
      }
    } else if ((event == E::object_end || event == E::array_end) && !frames.empty()) {
      const bool owner = pending && frames.size() == pending_depth;
      frames.pop_back();
      if (!owner || !error.empty()) return true;
      pending_depth = frames.size();
      const std::string message = ": field \"" + *pending + "\": the key appears twice (JSON " +
                                  "would silently keep the last one)";
      const Frame* parent = frames.empty() ? nullptr : &frames.back();
      const Frame* grand = frames.size() < 2 ? nullptr : &frames[frames.size() - 2];
      if (event == E::object_end && parsed.contains("name") && parsed["name"].is_string() &&
          parent && !parent->object && grand) {
        const std::string what = grand->key == "models"   ? "model"
                                 : grand->key == "spawns" ? "spawn"
                                                          : grand->key;
        error = path + ": " + what + " \"" + parsed["name"].get<std::string>() + "\"" + message;
      } else if (parent && parent->object && grand && grand->object && grand->key == "meshes" &&
                 frames.size() == 2) {
        error = path + ": mesh \"" + parent->key + "\"" + message;
      } else if (!parent) {
        error = path + message;
      } else if (parent->object) {
        pending = parent->key + (event == E::array_end ? "[]." : ".") + *pending;
      }
    }
    return true;
  };
  try {
    Json j = Json::parse(text, watch);
    if (!error.empty()) return fail(error);
    return j;
  } catch (const Json::exception& e) {
    return fail(path + ": not valid JSON: " + strip_json_exception(e.what()));
  }
}

std::string show(double x) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.6g", x);
  return buf;
}

std::string describe(const Json& j) {
  switch (j.type()) {
    case Json::value_t::null:
      return "null";
    case Json::value_t::boolean:
      return j.get<bool>() ? "true" : "false";
    case Json::value_t::string:
      return "the string \"" + j.get<std::string>() + "\"";
    case Json::value_t::array:
      return "an array of " + std::to_string(j.size());
    case Json::value_t::object:
      return "an object";
    default:
      return "the number " + j.dump();
  }
}

// ---------------------------------------------------------------------------------------------
// Fields with errors that say where: `world.json: model "crate_2": field "pose.q": ...`.

struct Where {
  std::string prefix;  // `world.json: model "crate_2"`

  std::unexpected<Error> error(const std::string& field, const std::string& message) const {
    if (field.empty()) return fail(prefix + ": " + message);
    return fail(prefix + ": field \"" + field + "\": " + message);
  }
  std::unexpected<Error> error(const std::string& message) const { return error("", message); }
};

std::string join(std::initializer_list<const char*> names) {
  std::string out;
  for (const char* n : names) out += (out.empty() ? "" : ", ") + std::string(n);
  return out;
}

std::string dotted(const std::string& parent, const std::string& key) {
  return parent.empty() ? key : parent + "." + key;
}

Result<void> object_with(const Where& w, const Json& j, const std::string& field,
                         std::initializer_list<const char*> allowed) {
  if (!j.is_object()) return w.error(field, "expected an object, got " + describe(j));
  for (const auto& item : j.items()) {
    const std::string& key = item.key();  // not a structured binding: clang-14 cannot capture one
    const bool known =
        std::any_of(allowed.begin(), allowed.end(), [&](const char* a) { return key == a; });
    if (!known) {
      return w.error(dotted(field, key), "unknown key (allowed: " + join(allowed) + ")");
    }
  }
  return {};
}

Result<float> number(const Where& w, const Json& j, const std::string& field) {
  if (!j.is_number()) return w.error(field, "expected a number, got " + describe(j));
  const double v = j.get<double>();
  if (!std::isfinite(v) || std::fabs(v) > 3.0e38) {
    return w.error(field, "expected a finite number, got " + j.dump());
  }
  return static_cast<float>(v);
}

Result<std::vector<float>> numbers(const Where& w, const Json& j, const std::string& field,
                                   std::size_t min_count, std::size_t max_count) {
  const std::string want = min_count == max_count
                               ? std::to_string(min_count)
                               : std::to_string(min_count) + " or " + std::to_string(max_count);
  if (!j.is_array()) return w.error(field, "expected " + want + " numbers, got " + describe(j));
  if (j.size() < min_count || j.size() > max_count) {
    return w.error(field, "expected " + want + " numbers, got " + std::to_string(j.size()));
  }
  std::vector<float> out;
  for (std::size_t i = 0; i < j.size(); ++i) {
    auto v = number(w, j[i], field + "[" + std::to_string(i) + "]");
    if (!v) return std::unexpected(v.error());
    out.push_back(*v);
  }
  return out;
}

Result<Vec3> vec3(const Where& w, const Json& j, const std::string& field) {
  auto v = numbers(w, j, field, 3, 3);
  if (!v) return std::unexpected(v.error());
  return Vec3((*v)[0], (*v)[1], (*v)[2]);
}

Result<float> positive(const Where& w, const Json& j, const std::string& field) {
  auto v = number(w, j, field);
  if (v && *v <= 0) return w.error(field, "must be greater than 0, got " + j.dump());
  return v;
}

Result<float> in_range(const Where& w, const Json& j, const std::string& field, float lo,
                       float hi) {
  auto v = number(w, j, field);
  if (v && (*v < lo || *v > hi)) {
    return w.error(field, "must be in " + show(lo) + ".." + show(hi) + ", got " + j.dump());
  }
  return v;
}

Result<std::uint32_t> whole(const Where& w, const Json& obj, const char* key,
                            std::uint32_t fallback, std::uint32_t lo, std::uint32_t hi) {
  if (!obj.contains(key)) return fallback;
  const Json& j = obj[key];
  if (!j.is_number_integer() && !j.is_number_unsigned()) {
    return w.error(key, "expected a whole number, got " + describe(j));
  }
  const auto v = j.get<std::int64_t>();
  if (v < lo || v > hi) {
    return w.error(key, "must be in " + std::to_string(lo) + ".." + std::to_string(hi) + ", got " +
                            std::to_string(v));
  }
  return static_cast<std::uint32_t>(v);
}

Result<std::string> text(const Where& w, const Json& j, const std::string& field) {
  if (!j.is_string()) return w.error(field, "expected a string, got " + describe(j));
  const std::string s = j.get<std::string>();
  if (s.empty()) return w.error(field, "must not be empty");
  return s;
}

// ---------------------------------------------------------------------------------------------
// Poses, colours, materials.

Result<Quat> unit_quat(const Where& w, Quat q, const std::string& field) {
  const float n = q.norm();
  if (!(n > 0)) return w.error(field, "the zero quaternion is not a rotation");
  if (std::fabs(n - 1) > kUnitTolerance) {
    return w.error(field,
                   "not a unit quaternion (norm " + show(n) + "); give (w, x, y, z) of length 1");
  }
  return normalize_fast(q);
}

Result<Pose> read_pose(const Where& w, const Json& j, const std::string& field) {
  if (auto ok = object_with(w, j, field, {"q", "ypr_deg", "p"}); !ok) {
    return std::unexpected(ok.error());
  }
  Pose pose;
  if (j.contains("q") && j.contains("ypr_deg")) {
    return w.error(field, "give either \"q\" or \"ypr_deg\", not both");
  }
  if (j.contains("q")) {
    auto v = numbers(w, j["q"], field + ".q", 4, 4);
    if (!v) return std::unexpected(v.error());
    auto q = unit_quat(w, {(*v)[0], (*v)[1], (*v)[2], (*v)[3]}, field + ".q");
    if (!q) return std::unexpected(q.error());
    pose.q = *q;
  } else if (j.contains("ypr_deg")) {
    auto v = vec3(w, j["ypr_deg"], field + ".ypr_deg");
    if (!v) return std::unexpected(v.error());
    pose.q = from_matrix(rotation_ypr(radians(v->x), radians(v->y), radians(v->z)));
  }
  if (j.contains("p")) {
    auto p = vec3(w, j["p"], field + ".p");
    if (!p) return std::unexpected(p.error());
    pose.p = *p;
  }
  return pose;
}

std::uint32_t pack_rgba(float r, float g, float b, float a) {
  auto byte = [](float c) {
    return static_cast<std::uint32_t>(std::lround(std::clamp(c, 0.0f, 1.0f) * 255.0f));
  };
  return (byte(r) << 24) | (byte(g) << 16) | (byte(b) << 8) | byte(a);
}

Result<std::uint32_t> read_color(const Where& w, const Json& j, const std::string& field) {
  if (j.is_string()) {
    const std::string s = j.get<std::string>();
    const bool hex = (s.size() == 7 || s.size() == 9) && s[0] == '#' &&
                     std::all_of(s.begin() + 1, s.end(), [](char c) {
                       return std::isxdigit(static_cast<unsigned char>(c));
                     });
    if (!hex) {
      return w.error(
          field, "expected \"#rrggbb\", \"#rrggbbaa\" or [r, g, b, a] in 0..1, got \"" + s + "\"");
    }
    const auto v = static_cast<std::uint32_t>(std::stoul(s.substr(1), nullptr, 16));
    return s.size() == 7 ? (v << 8) | 0xffu : v;
  }
  auto v = numbers(w, j, field, 3, 4);
  if (!v) return std::unexpected(v.error());
  for (std::size_t i = 0; i < v->size(); ++i) {
    if ((*v)[i] < 0 || (*v)[i] > 1) {
      return w.error(field, "colour components are in 0..1, got " + j.dump());
    }
  }
  return pack_rgba((*v)[0], (*v)[1], (*v)[2], v->size() == 4 ? (*v)[3] : 1.0f);
}

// The material keys, at the top of `j` (a model's "material" or a glTF node's "extras").
Result<void> read_material_keys(const Where& w, const Json& j, const std::string& field,
                                Material& m) {
  if (j.contains("density") && j.contains("mass")) {
    return w.error(field, "give either \"density\" or \"mass\", not both");
  }
  if (j.contains("restitution")) {
    auto v = in_range(w, j["restitution"], dotted(field, "restitution"), 0, 1);
    if (!v) return std::unexpected(v.error());
    m.restitution = *v;
  }
  if (j.contains("friction")) {
    auto v = in_range(w, j["friction"], dotted(field, "friction"), 0, 100);
    if (!v) return std::unexpected(v.error());
    m.friction = *v;
  }
  if (j.contains("density")) {
    auto v = positive(w, j["density"], dotted(field, "density"));
    if (!v) return std::unexpected(v.error());
    m.density = *v;
  }
  if (j.contains("mass")) {
    auto v = positive(w, j["mass"], dotted(field, "mass"));
    if (!v) return std::unexpected(v.error());
    m.mass = *v;
  }
  if (j.contains("color")) {
    auto v = read_color(w, j["color"], dotted(field, "color"));
    if (!v) return std::unexpected(v.error());
    m.color = *v;
  }
  return {};
}

Result<ModelKind> read_kind(const Where& w, const Json& j, const std::string& field) {
  auto s = text(w, j, field);
  if (!s) return std::unexpected(s.error());
  if (*s == "stationary") return ModelKind::Stationary;
  if (*s == "dynamic") return ModelKind::Dynamic;
  if (*s == "kinematic") return ModelKind::Kinematic;
  return w.error(field,
                 "expected \"stationary\", \"dynamic\" or \"kinematic\", got \"" + *s + "\"");
}

// Velocities at the top of `j`; a stationary model cannot have them.
Result<void> read_velocities(const Where& w, const Json& j, const std::string& field,
                             ModelDef& def) {
  for (const char* key : {"velocity", "angular_velocity"}) {
    if (!j.contains(key)) continue;
    if (def.kind == ModelKind::Stationary) {
      return w.error(dotted(field, key),
                     "a stationary model never moves; make it dynamic or "
                     "kinematic, or drop the velocity");
    }
    auto v = vec3(w, j[key], dotted(field, key));
    if (!v) return std::unexpected(v.error());
    (std::strcmp(key, "velocity") == 0 ? def.linear_velocity : def.angular_velocity) = *v;
  }
  return {};
}

// ---------------------------------------------------------------------------------------------
// Mesh definitions.

Result<ShapeKind> read_shape(const Where& w, const Json& j) {
  auto s = text(w, j, "shape");
  if (!s) return std::unexpected(s.error());
  if (*s == "auto") return ShapeKind::Auto;
  if (*s == "sphere") return ShapeKind::Sphere;
  if (*s == "convex") return ShapeKind::Convex;
  if (*s == "mesh") return ShapeKind::Mesh;
  return w.error("shape",
                 "expected \"auto\", \"sphere\", \"convex\" or \"mesh\", got \"" + *s + "\"");
}

Result<float> required_positive(const Where& w, const Json& j, const char* key) {
  if (!j.contains(key)) return w.error(key, "missing (a number greater than 0)");
  return positive(w, j[key], key);
}

Result<Mesh> read_primitive(const Where& w, const Json& j) {
  auto kind = text(w, j["primitive"], "primitive");
  if (!kind) return std::unexpected(kind.error());
  const std::string& k = *kind;
  auto check = [&](std::initializer_list<const char*> keys) { return object_with(w, j, "", keys); };
  Result<Mesh> mesh = fail("");
  if (k == "box") {
    if (auto ok = check({"primitive", "shape", "half_extents"}); !ok)
      return std::unexpected(ok.error());
    if (!j.contains("half_extents")) return w.error("half_extents", "missing ([x, y, z] in m)");
    auto h = vec3(w, j["half_extents"], "half_extents");
    if (!h) return std::unexpected(h.error());
    mesh = primitives::box(*h);
  } else if (k == "ico_sphere") {
    if (auto ok = check({"primitive", "shape", "radius", "subdivisions"}); !ok)
      return std::unexpected(ok.error());
    auto r = required_positive(w, j, "radius");
    if (!r) return std::unexpected(r.error());
    auto s = whole(w, j, "subdivisions", 2, 0, 6);
    if (!s) return std::unexpected(s.error());
    mesh = primitives::ico_sphere(*r, *s);
  } else if (k == "uv_sphere") {
    if (auto ok = check({"primitive", "shape", "radius", "segments", "rings"}); !ok)
      return std::unexpected(ok.error());
    auto r = required_positive(w, j, "radius");
    if (!r) return std::unexpected(r.error());
    auto s = whole(w, j, "segments", 32, 3, 1024);
    if (!s) return std::unexpected(s.error());
    auto n = whole(w, j, "rings", 16, 2, 1024);
    if (!n) return std::unexpected(n.error());
    mesh = primitives::uv_sphere(*r, *s, *n);
  } else if (k == "cylinder") {
    if (auto ok = check({"primitive", "shape", "radius", "half_height", "segments"}); !ok)
      return std::unexpected(ok.error());
    auto r = required_positive(w, j, "radius");
    if (!r) return std::unexpected(r.error());
    auto h = required_positive(w, j, "half_height");
    if (!h) return std::unexpected(h.error());
    auto s = whole(w, j, "segments", 32, 3, 1024);
    if (!s) return std::unexpected(s.error());
    mesh = primitives::cylinder(*r, *h, *s);
  } else if (k == "capsule") {
    if (auto ok = check({"primitive", "shape", "radius", "half_height", "segments", "rings"}); !ok)
      return std::unexpected(ok.error());
    auto r = required_positive(w, j, "radius");
    if (!r) return std::unexpected(r.error());
    auto h = required_positive(w, j, "half_height");
    if (!h) return std::unexpected(h.error());
    auto s = whole(w, j, "segments", 24, 3, 1024);
    if (!s) return std::unexpected(s.error());
    auto n = whole(w, j, "rings", 6, 1, 1024);
    if (!n) return std::unexpected(n.error());
    mesh = primitives::capsule(*r, *h, *s, *n);
  } else if (k == "torus") {
    if (auto ok = check({"primitive", "shape", "major_radius", "minor_radius", "major_segments",
                         "minor_segments"});
        !ok)
      return std::unexpected(ok.error());
    auto big = required_positive(w, j, "major_radius");
    if (!big) return std::unexpected(big.error());
    auto small = required_positive(w, j, "minor_radius");
    if (!small) return std::unexpected(small.error());
    auto s = whole(w, j, "major_segments", 32, 3, 1024);
    if (!s) return std::unexpected(s.error());
    auto n = whole(w, j, "minor_segments", 16, 3, 1024);
    if (!n) return std::unexpected(n.error());
    mesh = primitives::torus(*big, *small, *s, *n);
  } else if (k == "plane") {
    if (auto ok = check({"primitive", "shape", "half_x", "half_z", "subdivisions"}); !ok)
      return std::unexpected(ok.error());
    auto hx = required_positive(w, j, "half_x");
    if (!hx) return std::unexpected(hx.error());
    auto hz = required_positive(w, j, "half_z");
    if (!hz) return std::unexpected(hz.error());
    auto s = whole(w, j, "subdivisions", 1, 1, 1024);
    if (!s) return std::unexpected(s.error());
    mesh = primitives::plane(*hx, *hz, *s);
  } else {
    return w.error("primitive", "unknown primitive \"" + k +
                                    "\" (box, ico_sphere, uv_sphere, cylinder, capsule, torus, "
                                    "plane)");
  }
  if (!mesh) return w.error(mesh.error().message);
  return mesh;
}

fs::path resolve(const fs::path& base_dir, const std::string& file) {
  const fs::path p(file);
  return p.is_absolute() ? p : base_dir / p;
}

Result<Mesh> read_mesh_file(const Where& w, const Json& j, const fs::path& base_dir) {
  if (auto ok = object_with(w, j, "", {"file", "scale", "shape"}); !ok) {
    return std::unexpected(ok.error());
  }
  auto file = text(w, j["file"], "file");
  if (!file) return std::unexpected(file.error());
  const fs::path path = resolve(base_dir, *file);
  std::error_code ec;
  if (!fs::is_regular_file(path, ec)) {
    return w.error("file", "file not found: " + path.string());
  }
  auto mesh = load_mesh(path.string());
  if (!mesh) return w.error("file", mesh.error().message);
  if (j.contains("scale")) {
    Vec3 s(1.0f);
    if (j["scale"].is_number()) {
      auto v = positive(w, j["scale"], "scale");
      if (!v) return std::unexpected(v.error());
      s = Vec3(*v);
    } else {
      auto v = vec3(w, j["scale"], "scale");
      if (!v) return std::unexpected(v.error());
      if (v->x <= 0 || v->y <= 0 || v->z <= 0) {
        return w.error("scale",
                       "every factor must be greater than 0 (a mirror would turn the "
                       "mesh inside out)");
      }
      s = *v;
    }
    for (Vec3& p : mesh->vertices) p *= s;
  }
  return mesh;
}

Result<WorldFile::MeshEntry> read_mesh(const Where& w, const std::string& name, const Json& j,
                                       const fs::path& base_dir) {
  if (!j.is_object()) return w.error("expected an object, got " + describe(j));
  const bool primitive = j.contains("primitive"), file = j.contains("file");
  if (primitive == file) {
    return w.error(primitive ? "give either \"primitive\" or \"file\", not both"
                             : "needs \"primitive\" (box, ico_sphere, ...) or \"file\" (OBJ, "
                               ".gltf, .glb)");
  }
  WorldFile::MeshEntry entry;
  entry.name = name;
  if (j.contains("shape")) {
    auto s = read_shape(w, j["shape"]);
    if (!s) return std::unexpected(s.error());
    entry.shape = *s;
  }
  auto mesh = primitive ? read_primitive(w, j) : read_mesh_file(w, j, base_dir);
  if (!mesh) return std::unexpected(mesh.error());
  entry.mesh = std::move(*mesh);
  return entry;
}

// ---------------------------------------------------------------------------------------------
// glTF scenes: every node with a mesh becomes a model. Reads .gltf (embedded data: URIs or
// external buffers) and .glb; positions FLOAT VEC3; indices u8/u16/u32 or none; TRIANGLES,
// TRIANGLE_STRIP, TRIANGLE_FAN. vw::load_gltf merges a whole scene into one mesh, so the
// per-node reading is here.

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

Result<std::vector<std::uint8_t>> decode_base64(const std::string& s) {
  static constexpr std::string_view kAlphabet =
      "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
  std::vector<std::uint8_t> out;
  std::uint32_t acc = 0;
  int bits = 0;
  for (char c : s) {
    if (c == '=') break;
    if (c == '\n' || c == '\r' || c == ' ') continue;
    const auto pos = kAlphabet.find(c);
    if (pos == std::string_view::npos) return fail("invalid base64 character");
    acc = (acc << 6) | static_cast<std::uint32_t>(pos);
    bits += 6;
    if (bits >= 8) {
      bits -= 8;
      out.push_back(static_cast<std::uint8_t>((acc >> bits) & 0xffu));
    }
  }
  return out;
}

std::uint32_t read_u32(const std::string& bytes, std::size_t at) {
  std::uint32_t v = 0;
  std::memcpy(&v, bytes.data() + at, 4);
  return v;  // glb is little-endian, as is every host we build for
}
static_assert(std::endian::native == std::endian::little);

struct GltfScene {
  std::string file_name;
  Json doc;
  std::vector<std::vector<std::uint8_t>> buffers;
};

Result<GltfScene> open_gltf(const Where& w, const fs::path& path) {
  GltfScene g{path.filename().string(), {}, {}};
  std::error_code ec;
  if (!fs::is_regular_file(path, ec)) return w.error("file not found: " + path.string());
  auto bytes = read_bytes(path.string());
  if (!bytes) return w.error(bytes.error().message);
  std::string json_text;
  std::vector<std::uint8_t> bin;
  bool has_bin = false;
  if (bytes->size() >= 4 && bytes->compare(0, 4, "glTF") == 0) {
    if (bytes->size() < 20) return w.error("truncated .glb header");
    if (read_u32(*bytes, 4) != 2) return w.error("only glTF 2.0 .glb files are supported");
    std::size_t at = 12;
    const std::size_t end = std::min<std::size_t>(read_u32(*bytes, 8), bytes->size());
    while (at + 8 <= end) {
      const std::uint32_t length = read_u32(*bytes, at), type = read_u32(*bytes, at + 4);
      if (at + 8 + length > end) return w.error("truncated .glb chunk");
      if (type == 0x4E4F534Au && json_text.empty()) {
        json_text = bytes->substr(at + 8, length);
      } else if (type == 0x004E4942u && !has_bin) {
        bin.assign(bytes->begin() + static_cast<std::ptrdiff_t>(at + 8),
                   bytes->begin() + static_cast<std::ptrdiff_t>(at + 8 + length));
        has_bin = true;
      }
      at += 8 + ((length + 3u) & ~3u);
    }
    if (json_text.empty()) return w.error("the .glb has no JSON chunk");
  } else {
    json_text = std::move(*bytes);
  }
  try {
    g.doc = Json::parse(json_text);
  } catch (const Json::exception& e) {
    return w.error("not valid glTF JSON: " + strip_json_exception(e.what()));
  }
  if (!g.doc.is_object()) return w.error("not a glTF document");
  if (g.doc.contains("extensionsRequired") && !g.doc["extensionsRequired"].empty()) {
    return w.error("requires glTF extensions that are not supported: " +
                   g.doc["extensionsRequired"].dump());
  }
  const Json& buffers = g.doc.contains("buffers") ? g.doc["buffers"] : Json::array();
  for (std::size_t i = 0; i < buffers.size(); ++i) {
    const Json& b = buffers[i];
    const std::string label = "buffer " + std::to_string(i);
    std::vector<std::uint8_t> data;
    if (!b.contains("uri")) {
      if (i != 0 || !has_bin) return w.error(label + " has no uri and there is no .glb BIN chunk");
      data = bin;
    } else {
      const std::string uri = b.value("uri", "");
      if (uri.rfind("data:", 0) == 0) {
        const auto comma = uri.find(";base64,");
        if (comma == std::string::npos) return w.error(label + ": only base64 data URIs");
        auto decoded = decode_base64(uri.substr(comma + 8));
        if (!decoded) return w.error(label + ": " + decoded.error().message);
        data = std::move(*decoded);
      } else {
        const fs::path file = path.parent_path() / uri;
        auto raw = read_bytes(file.string());
        if (!raw) return w.error(label + ": " + raw.error().message);
        data.assign(raw->begin(), raw->end());
      }
    }
    const auto declared = b.value("byteLength", std::uint64_t{0});
    if (data.size() < declared) {
      return w.error(label + " holds " + std::to_string(data.size()) + " bytes, byteLength says " +
                     std::to_string(declared));
    }
    g.buffers.push_back(std::move(data));
  }
  return g;
}

struct AccessorView {
  const std::uint8_t* data = nullptr;
  std::size_t count = 0, stride = 0;
};

// An accessor's bytes, bounds-checked; `type` "VEC3" or "SCALAR".
Result<AccessorView> accessor_view(const GltfScene& g, const Where& w, const Json& index,
                                   const char* type, std::size_t element_size,
                                   const std::string& role) {
  const Json& accessors = g.doc.contains("accessors") ? g.doc["accessors"] : Json::array();
  if (!index.is_number_unsigned() || index.get<std::size_t>() >= accessors.size()) {
    return w.error(role + ": accessor " + index.dump() + " does not exist");
  }
  const Json& a = accessors[index.get<std::size_t>()];
  const std::string label = role + " (accessor " + index.dump() + ")";
  if (a.value("type", "") != type) return w.error(label + ": expected type " + type);
  if (a.contains("sparse")) return w.error(label + ": sparse accessors are not supported");
  if (!a.contains("bufferView")) return w.error(label + ": has no bufferView");
  const Json& views = g.doc.contains("bufferViews") ? g.doc["bufferViews"] : Json::array();
  const auto vi = a.value("bufferView", std::size_t{0});
  if (vi >= views.size()) return w.error(label + ": bufferView does not exist");
  const Json& v = views[vi];
  const auto bi = v.value("buffer", std::size_t{0});
  if (bi >= g.buffers.size()) return w.error(label + ": buffer does not exist");
  AccessorView out;
  out.count = a.value("count", std::size_t{0});
  out.stride = v.value("byteStride", element_size);
  if (out.stride < element_size) return w.error(label + ": byteStride too small");
  const std::size_t offset =
      v.value("byteOffset", std::size_t{0}) + a.value("byteOffset", std::size_t{0});
  const std::size_t view_length = v.value("byteLength", std::size_t{0});
  const std::size_t needed = out.count == 0 ? 0 : (out.count - 1) * out.stride + element_size;
  if (a.value("byteOffset", std::size_t{0}) + needed > view_length ||
      v.value("byteOffset", std::size_t{0}) + view_length > g.buffers[bi].size()) {
    return w.error(label + ": reads past the end of its buffer");
  }
  out.data = g.buffers[bi].data() + offset;
  return out;
}

struct GltfMesh {
  Mesh mesh;
  std::optional<std::uint32_t> color;  // the first material's baseColorFactor
};

Result<GltfMesh> read_gltf_mesh(const GltfScene& g, const Where& w, std::size_t mesh_index) {
  const Json& meshes = g.doc.contains("meshes") ? g.doc["meshes"] : Json::array();
  if (mesh_index >= meshes.size()) {
    return w.error("mesh " + std::to_string(mesh_index) + " does not exist");
  }
  const std::string label = "mesh " + std::to_string(mesh_index);
  GltfMesh out;
  std::unordered_map<PositionKey, std::uint32_t, PositionHash> welded;
  const Json& prims =
      meshes[mesh_index].contains("primitives") ? meshes[mesh_index]["primitives"] : Json::array();
  for (std::size_t p = 0; p < prims.size(); ++p) {
    const Json& prim = prims[p];
    const int mode = prim.value("mode", 4);
    if (mode != 4 && mode != 5 && mode != 6) continue;  // points and lines have no surface
    const std::string role = label + " primitive " + std::to_string(p);
    if (!prim.contains("attributes") || !prim["attributes"].contains("POSITION")) {
      return w.error(role + ": has no POSITION");
    }
    const Json& pos_index = prim["attributes"]["POSITION"];
    const Json& accessors = g.doc.contains("accessors") ? g.doc["accessors"] : Json::array();
    if (pos_index.is_number_unsigned() && pos_index.get<std::size_t>() < accessors.size() &&
        accessors[pos_index.get<std::size_t>()].value("componentType", 0) != 5126) {
      return w.error(role + ": POSITION must be FLOAT");
    }
    auto positions = accessor_view(g, w, pos_index, "VEC3", 12, role + " POSITION");
    if (!positions) return std::unexpected(positions.error());
    std::vector<std::uint32_t> local(positions->count);
    for (std::size_t i = 0; i < positions->count; ++i) {
      float xyz[3];
      std::memcpy(xyz, positions->data + i * positions->stride, sizeof xyz);
      Vec3 v(xyz[0], xyz[1], xyz[2]);
      if (!std::isfinite(v.x) || !std::isfinite(v.y) || !std::isfinite(v.z)) {
        return w.error(role + ": POSITION " + std::to_string(i) + " is not finite");
      }
      auto bits = [](float x) { return std::bit_cast<std::uint32_t>(x == 0.0f ? 0.0f : x); };
      const PositionKey key{{bits(v.x), bits(v.y), bits(v.z)}};
      auto [it, fresh] = welded.emplace(key, static_cast<std::uint32_t>(out.mesh.vertices.size()));
      if (fresh) out.mesh.vertices.push_back(v);
      local[i] = it->second;
    }
    std::vector<std::uint32_t> idx;
    if (prim.contains("indices")) {
      const Json& ii = prim["indices"];
      const int ct = ii.is_number_unsigned() && ii.get<std::size_t>() < accessors.size()
                         ? accessors[ii.get<std::size_t>()].value("componentType", 0)
                         : 0;
      const std::size_t size = ct == 5121 ? 1 : ct == 5123 ? 2 : ct == 5125 ? 4 : 0;
      if (size == 0) return w.error(role + ": indices must be u8, u16 or u32");
      auto view = accessor_view(g, w, ii, "SCALAR", size, role + " indices");
      if (!view) return std::unexpected(view.error());
      for (std::size_t i = 0; i < view->count; ++i) {
        std::uint32_t v = 0;
        std::memcpy(&v, view->data + i * view->stride, size);
        if (v >= local.size()) {
          return w.error(role + ": index " + std::to_string(v) + " is out of range (" +
                         std::to_string(local.size()) + " positions)");
        }
        idx.push_back(v);
      }
    } else {
      for (std::size_t i = 0; i < local.size(); ++i) idx.push_back(static_cast<std::uint32_t>(i));
    }
    auto emit = [&](std::uint32_t a, std::uint32_t b, std::uint32_t c) {
      const Triangle t{local[a], local[b], local[c]};
      if (t[0] != t[1] && t[1] != t[2] && t[0] != t[2]) out.mesh.triangles.push_back(t);
    };
    if (mode == 4) {
      if (idx.size() % 3 != 0) return w.error(role + ": index count is not a multiple of 3");
      for (std::size_t i = 0; i + 2 < idx.size(); i += 3) emit(idx[i], idx[i + 1], idx[i + 2]);
    } else if (mode == 5) {
      for (std::size_t i = 0; i + 2 < idx.size(); ++i) {
        if (i % 2 == 0)
          emit(idx[i], idx[i + 1], idx[i + 2]);
        else
          emit(idx[i + 1], idx[i], idx[i + 2]);
      }
    } else {
      for (std::size_t i = 1; i + 1 < idx.size(); ++i) emit(idx[0], idx[i], idx[i + 1]);
    }
    if (!out.color && prim.contains("material") && prim["material"].is_number_unsigned()) {
      const Json& materials = g.doc.contains("materials") ? g.doc["materials"] : Json::array();
      const auto mi = prim["material"].get<std::size_t>();
      if (mi < materials.size() && materials[mi].contains("pbrMetallicRoughness") &&
          materials[mi]["pbrMetallicRoughness"].contains("baseColorFactor")) {
        const Json& c = materials[mi]["pbrMetallicRoughness"]["baseColorFactor"];
        if (c.is_array() && c.size() == 4 &&
            std::all_of(c.begin(), c.end(), [](const Json& x) { return x.is_number(); })) {
          out.color =
              pack_rgba(c[0].get<float>(), c[1].get<float>(), c[2].get<float>(), c[3].get<float>());
        }
      }
    }
  }
  if (out.mesh.triangles.empty()) return w.error(label + ": has no triangles");
  return out;
}

Result<glm::dmat4> node_local(const Where& w, const Json& node) {
  if (node.contains("matrix")) {
    auto m = numbers(w, node["matrix"], "matrix", 16, 16);
    if (!m) return std::unexpected(m.error());
    glm::dmat4 out(1.0);
    for (int c = 0; c < 4; ++c) {
      for (int r = 0; r < 4; ++r) out[c][r] = (*m)[static_cast<std::size_t>(c * 4 + r)];
    }
    return out;
  }
  glm::dvec3 t(0.0), s(1.0);
  glm::dquat q(1.0, 0.0, 0.0, 0.0);
  if (node.contains("translation")) {
    auto v = vec3(w, node["translation"], "translation");
    if (!v) return std::unexpected(v.error());
    t = glm::dvec3(*v);
  }
  if (node.contains("rotation")) {
    auto v = numbers(w, node["rotation"], "rotation", 4, 4);  // glTF order: x, y, z, w
    if (!v) return std::unexpected(v.error());
    auto unit = unit_quat(w, {(*v)[3], (*v)[0], (*v)[1], (*v)[2]}, "rotation");
    if (!unit) return std::unexpected(unit.error());
    q = glm::dquat(unit->a, unit->b, unit->c, unit->d);
  }
  if (node.contains("scale")) {
    auto v = vec3(w, node["scale"], "scale");
    if (!v) return std::unexpected(v.error());
    s = glm::dvec3(*v);
  }
  const glm::dmat3 r = glm::mat3_cast(q);
  glm::dmat4 out(1.0);
  for (int c = 0; c < 3; ++c) out[c] = glm::dvec4(r[c] * s[c], 0.0);
  out[3] = glm::dvec4(t, 1.0);
  return out;
}

// Splits a node's world matrix into a pose (rotation + translation) and the linear part left
// over (scale, shear, mirror), which is baked into the node's mesh.
struct SplitTransform {
  Pose pose;
  glm::dmat3 baked{1.0};
  bool mirrored = false;
};

Result<SplitTransform> split(const Where& w, const glm::dmat4& m) {
  const glm::dmat3 a(m);
  const double det = glm::determinant(a);
  if (!(std::fabs(det) > 1e-18)) return w.error("its transform has zero scale");
  const glm::dmat3 signed_a = det < 0 ? -a : a;
  auto r = orthonormalize(Mat3(signed_a));
  if (!r) return w.error("its transform: " + r.error().message);
  SplitTransform out;
  out.pose.q = from_matrix(*r);
  out.pose.p = Vec3(m[3]);
  out.baked = glm::transpose(glm::dmat3(to_matrix(out.pose.q))) * a;
  out.mirrored = det < 0;
  return out;
}

bool is_identity(const glm::dmat3& m) {
  for (int c = 0; c < 3; ++c) {
    for (int r = 0; r < 3; ++r) {
      if (std::fabs(m[c][r] - (c == r ? 1.0 : 0.0)) > 1e-6) return false;
    }
  }
  return true;
}

Result<void> read_gltf_scene(const Where& file_where, const fs::path& path, WorldFile& out) {
  const Where scene_where{file_where.prefix + ": gltf_scene \"" + path.filename().string() + "\""};
  auto g = open_gltf(scene_where, path);
  if (!g) return std::unexpected(g.error());
  const Json empty = Json::array();
  const Json& nodes = g->doc.contains("nodes") ? g->doc["nodes"] : empty;
  std::vector<std::size_t> roots;
  const Json& scenes = g->doc.contains("scenes") ? g->doc["scenes"] : empty;
  if (!scenes.empty()) {
    const auto s = g->doc.value("scene", std::size_t{0});
    if (s >= scenes.size())
      return scene_where.error("scene " + std::to_string(s) + " does not exist");
    for (const Json& n : scenes[s].value("nodes", Json::array()))
      roots.push_back(n.get<std::size_t>());
  } else {
    std::vector<bool> child(nodes.size(), false);
    for (const Json& n : nodes) {
      for (const Json& c : n.value("children", Json::array())) {
        if (c.is_number_unsigned() && c.get<std::size_t>() < child.size())
          child[c.get<std::size_t>()] = true;
      }
    }
    for (std::size_t i = 0; i < nodes.size(); ++i) {
      if (!child[i]) roots.push_back(i);
    }
  }

  std::map<std::size_t, GltfMesh> raw;        // glTF mesh index -> mesh
  std::map<std::size_t, std::size_t> shared;  // glTF mesh index -> out.meshes index
  std::set<std::string> node_names;
  std::vector<bool> seen(nodes.size(), false);
  std::vector<std::pair<std::size_t, glm::dmat4>> stack;
  for (auto it = roots.rbegin(); it != roots.rend(); ++it) stack.emplace_back(*it, glm::dmat4(1.0));
  while (!stack.empty()) {
    const auto [index, parent] = stack.back();
    stack.pop_back();
    if (index >= nodes.size() || seen[index]) {
      return scene_where.error("node " + std::to_string(index) +
                               (index >= nodes.size() ? " does not exist" : " is reached twice"));
    }
    seen[index] = true;
    const Json& node = nodes[index];
    const std::string name = node.value("name", std::string{}).empty()
                                 ? "node_" + std::to_string(index)
                                 : node.value("name", std::string{});
    const Where w{scene_where.prefix + ": node \"" + name + "\""};
    auto local = node_local(w, node);
    if (!local) return std::unexpected(local.error());
    const glm::dmat4 world = parent * *local;
    const Json& children = node.contains("children") ? node["children"] : empty;
    for (auto c = children.rbegin(); c != children.rend(); ++c) {
      if (!c->is_number_unsigned()) return w.error("children", "expected node indices");
      stack.emplace_back(c->get<std::size_t>(), world);
    }
    const Json extras = node.contains("extras") ? node["extras"] : Json::object();
    if (auto ok = object_with(w, extras, "extras",
                              {"kind", "restitution", "friction", "density", "mass", "color",
                               "velocity", "angular_velocity", "spawn"});
        !ok) {
      return std::unexpected(ok.error());
    }
    const bool spawn =
        extras.contains("spawn") && extras["spawn"].is_boolean() && extras["spawn"].get<bool>();
    if (extras.contains("spawn") && !extras["spawn"].is_boolean()) {
      return w.error("extras.spawn", "expected true or false, got " + describe(extras["spawn"]));
    }
    if (!node.contains("mesh") && !spawn) continue;
    if (!node_names.insert(name).second) {
      return w.error("the node name is used twice (node names name the models; make them unique)");
    }
    auto parts = split(w, world);
    if (!parts) return std::unexpected(parts.error());
    if (spawn) {
      if (node.contains("mesh")) {
        return w.error("extras.spawn", "a spawn point is a node without a mesh");
      }
      out.spawns.push_back({name, parts->pose});
      continue;
    }
    if (!node["mesh"].is_number_unsigned()) return w.error("mesh", "expected a mesh index");
    const auto mesh_index = node["mesh"].get<std::size_t>();
    if (!raw.contains(mesh_index)) {
      auto m = read_gltf_mesh(*g, w, mesh_index);
      if (!m) return std::unexpected(m.error());
      raw.emplace(mesh_index, std::move(*m));
    }
    const GltfMesh& source = raw.at(mesh_index);

    WorldFile::ModelEntry model;
    model.origin = w.prefix;
    model.def.name = name;
    model.def.kind = ModelKind::Stationary;
    model.def.pose = parts->pose;
    if (source.color) model.def.material.color = *source.color;
    if (extras.contains("kind")) {
      auto k = read_kind(w, extras["kind"], "extras.kind");
      if (!k) return std::unexpected(k.error());
      model.def.kind = *k;
    }
    if (auto ok = read_material_keys(w, extras, "extras", model.def.material); !ok) {
      return std::unexpected(ok.error());
    }
    if (auto ok = read_velocities(w, extras, "extras", model.def); !ok) {
      return std::unexpected(ok.error());
    }

    // Nodes without scale share their glTF mesh; a scaled node gets its own, scale baked in.
    if (is_identity(parts->baked)) {
      if (!shared.contains(mesh_index)) {
        const std::string mesh_name =
            g->doc["meshes"][mesh_index].value("name", std::string{}).empty()
                ? "mesh_" + std::to_string(mesh_index)
                : g->doc["meshes"][mesh_index].value("name", std::string{});
        shared.emplace(mesh_index, out.meshes.size());
        out.meshes.push_back({g->file_name + ":" + mesh_name, source.mesh, ShapeKind::Auto});
      }
      model.mesh = shared.at(mesh_index);
    } else {
      Mesh baked = source.mesh;
      for (Vec3& v : baked.vertices) v = Vec3(parts->baked * glm::dvec3(v));
      if (parts->mirrored) {
        for (Triangle& t : baked.triangles) std::swap(t[1], t[2]);
      }
      model.mesh = out.meshes.size();
      out.meshes.push_back({g->file_name + ":node:" + name, std::move(baked), ShapeKind::Auto});
    }
    out.models.push_back(std::move(model));
  }
  return {};
}

// ---------------------------------------------------------------------------------------------
// The world file.

Result<void> read_models(const Where& file, const Json& models,
                         const std::map<std::string, std::size_t>& mesh_index,
                         std::vector<WorldFile::ModelEntry>& out, std::vector<bool>& used) {
  if (!models.is_array()) return file.error("models", "expected an array, got " + describe(models));
  for (std::size_t i = 0; i < models.size(); ++i) {
    const Json& m = models[i];
    Where w{file.prefix + ": model #" + std::to_string(i + 1)};
    if (!m.is_object()) return w.error("expected an object, got " + describe(m));
    if (!m.contains("name")) return w.error("name", "missing (every model has a unique name)");
    auto name = text(w, m["name"], "name");
    if (!name) return std::unexpected(name.error());
    w.prefix = file.prefix + ": model \"" + *name + "\"";
    if (auto ok = object_with(
            w, m, "", {"name", "mesh", "kind", "pose", "material", "velocity", "angular_velocity"});
        !ok) {
      return std::unexpected(ok.error());
    }
    WorldFile::ModelEntry entry;
    entry.origin = w.prefix;
    entry.def.name = *name;
    if (!m.contains("mesh")) return w.error("mesh", "missing (the name of a mesh in \"meshes\")");
    auto mesh = text(w, m["mesh"], "mesh");
    if (!mesh) return std::unexpected(mesh.error());
    const auto found = mesh_index.find(*mesh);
    if (found == mesh_index.end()) {
      return w.error("mesh", "unknown mesh \"" + *mesh + "\" (not in \"meshes\")");
    }
    entry.mesh = found->second;
    used[found->second] = true;
    if (!m.contains("kind")) {
      return w.error("kind", "missing (\"stationary\", \"dynamic\" or \"kinematic\")");
    }
    auto kind = read_kind(w, m["kind"], "kind");
    if (!kind) return std::unexpected(kind.error());
    entry.def.kind = *kind;
    if (m.contains("pose")) {
      auto pose = read_pose(w, m["pose"], "pose");
      if (!pose) return std::unexpected(pose.error());
      entry.def.pose = *pose;
    }
    if (m.contains("material")) {
      const Json& mat = m["material"];
      if (auto ok = object_with(w, mat, "material",
                                {"restitution", "friction", "density", "mass", "color"});
          !ok) {
        return std::unexpected(ok.error());
      }
      if (auto ok = read_material_keys(w, mat, "material", entry.def.material); !ok) {
        return std::unexpected(ok.error());
      }
    }
    if (auto ok = read_velocities(w, m, "", entry.def); !ok) return std::unexpected(ok.error());
    out.push_back(std::move(entry));
  }
  return {};
}

Result<void> read_spawns(const Where& file, const Json& spawns,
                         std::vector<scenes::SpawnPoint>& out) {
  if (!spawns.is_array()) return file.error("spawns", "expected an array, got " + describe(spawns));
  for (std::size_t i = 0; i < spawns.size(); ++i) {
    const Json& s = spawns[i];
    Where w{file.prefix + ": spawn #" + std::to_string(i + 1)};
    if (!s.is_object()) return w.error("expected an object, got " + describe(s));
    if (!s.contains("name")) return w.error("name", "missing");
    auto name = text(w, s["name"], "name");
    if (!name) return std::unexpected(name.error());
    w.prefix = file.prefix + ": spawn \"" + *name + "\"";
    if (auto ok = object_with(w, s, "", {"name", "pose"}); !ok) return std::unexpected(ok.error());
    scenes::SpawnPoint spawn{*name, Pose::identity()};
    if (!s.contains("pose")) return w.error("pose", "missing (where the head appears)");
    auto pose = read_pose(w, s["pose"], "pose");
    if (!pose) return std::unexpected(pose.error());
    spawn.pose = *pose;
    out.push_back(std::move(spawn));
  }
  return {};
}

}  // namespace

Result<WorldFile> read_world_file(const std::string& path) {
  auto bytes = read_bytes(path);
  if (!bytes) return std::unexpected(bytes.error());
  auto parsed = parse_json(path, *bytes);
  if (!parsed) return std::unexpected(parsed.error());
  const Json& j = *parsed;
  const Where file{path};
  if (auto ok = object_with(
          file, j, "",
          {"$schema", "version", "name", "gravity", "meshes", "models", "spawns", "gltf_scene"});
      !ok) {
    if (!j.is_object()) return file.error("expected a JSON object at the top level");
    return std::unexpected(ok.error());
  }
  const fs::path base_dir = fs::path(path).parent_path();
  WorldFile out;
  out.path = path;
  out.name = fs::path(path).stem().string();
  if (j.contains("version")) {
    if (!j["version"].is_number_integer() || j["version"].get<std::int64_t>() != kFormatVersion) {
      return file.error("version", "this reader knows version " + std::to_string(kFormatVersion) +
                                       ", got " + j["version"].dump());
    }
  }
  if (j.contains("name")) {
    auto name = text(file, j["name"], "name");
    if (!name) return std::unexpected(name.error());
    out.name = *name;
  }
  if (j.contains("gravity")) {
    auto g = vec3(file, j["gravity"], "gravity");
    if (!g) return std::unexpected(g.error());
    out.gravity = *g;
  }

  std::vector<WorldFile::MeshEntry> declared;
  std::map<std::string, std::size_t> mesh_index;
  if (j.contains("meshes")) {
    const Json& meshes = j["meshes"];
    if (!meshes.is_object()) {
      return file.error("meshes", "expected an object of named meshes, got " + describe(meshes));
    }
    for (const auto& [name, def] : meshes.items()) {
      const Where w{path + ": mesh \"" + name + "\""};
      if (name.empty()) return file.error("meshes", "a mesh name must not be empty");
      auto mesh = read_mesh(w, name, def, base_dir);
      if (!mesh) return std::unexpected(mesh.error());
      mesh_index.emplace(name, declared.size());
      declared.push_back(std::move(*mesh));
    }
  }
  std::vector<bool> used(declared.size(), false);
  std::vector<WorldFile::ModelEntry> models;
  if (j.contains("models")) {
    if (auto ok = read_models(file, j["models"], mesh_index, models, used); !ok) {
      return std::unexpected(ok.error());
    }
  }
  // Keep the meshes some model uses, in file order, and renumber.
  std::vector<std::size_t> renumber(declared.size(), 0);
  for (std::size_t i = 0; i < declared.size(); ++i) {
    if (!used[i]) continue;
    renumber[i] = out.meshes.size();
    out.meshes.push_back(std::move(declared[i]));
  }
  for (auto& m : models) m.mesh = renumber[m.mesh];
  out.models = std::move(models);

  if (j.contains("gltf_scene")) {
    auto file_name = text(file, j["gltf_scene"], "gltf_scene");
    if (!file_name) return std::unexpected(file_name.error());
    const fs::path scene_path = resolve(base_dir, *file_name);
    try {
      if (auto ok = read_gltf_scene(file, scene_path, out); !ok) return std::unexpected(ok.error());
    } catch (const Json::exception& e) {
      return file.error("gltf_scene", "malformed glTF " + scene_path.string() + ": " +
                                          strip_json_exception(e.what()));
    }
  }
  if (j.contains("spawns")) {
    if (auto ok = read_spawns(file, j["spawns"], out.spawns); !ok) {
      return std::unexpected(ok.error());
    }
  }

  std::set<std::string> names;
  for (const auto& m : out.models) {
    if (!names.insert(m.def.name).second) {
      return fail(m.origin + ": field \"name\": duplicate model name (names must be unique)");
    }
  }
  std::set<std::string> spawn_names;
  for (const auto& s : out.spawns) {
    if (!spawn_names.insert(s.name).second) {
      return fail(path + ": spawn \"" + s.name + "\": field \"name\": duplicate spawn name");
    }
  }
  std::set<std::string> mesh_names;
  for (const auto& m : out.meshes) {
    if (!mesh_names.insert(m.name).second) {
      return fail(path + ": mesh \"" + m.name +
                  "\": the name is used twice (a mesh of "
                  "\"meshes\" has the name of a glTF mesh)");
    }
  }
  return out;
}

Result<scenes::SceneInfo> add_world_file(World& world, const WorldFile& file) {
  if (file.gravity) {
    const Vec3 d = *file.gravity - world.def().gravity;
    if (std::fabs(d.x) > 1e-6f || std::fabs(d.y) > 1e-6f || std::fabs(d.z) > 1e-6f) {
      return fail(file.path +
                  ": field \"gravity\": the world was created with another gravity; "
                  "create it from world_def(file) or use open_world_file");
    }
  }
  std::vector<MeshId> ids;
  for (const auto& m : file.meshes) {
    auto id = world.add_mesh(m.name, m.mesh, m.shape);
    if (!id) return fail(file.path + ": mesh \"" + m.name + "\": " + id.error().message);
    ids.push_back(*id);
  }
  for (const auto& m : file.models) {
    ModelDef def = m.def;
    def.mesh = ids[m.mesh];
    if (auto id = world.add_model(def); !id) {
      // World's message starts "model 'name': "; the origin already names the model.
      std::string message = id.error().message;
      const std::string own = "model '" + def.name + "': ";
      if (message.rfind(own, 0) == 0) message.erase(0, own.size());
      return fail(m.origin + ": " + message);
    }
  }
  return scenes::SceneInfo{file.name, file.spawns};
}

Result<scenes::SceneInfo> load_world_file(World& world, const std::string& path) {
  auto file = read_world_file(path);
  if (!file) return std::unexpected(file.error());
  return add_world_file(world, *file);
}

WorldDef world_def(const WorldFile& file, WorldDef base) {
  if (file.gravity) base.gravity = *file.gravity;
  return base;
}

Result<LoadedWorld> open_world_file(const std::string& path, const WorldDef& base) {
  auto file = read_world_file(path);
  if (!file) return std::unexpected(file.error());
  LoadedWorld out;
  out.world = std::make_unique<World>(world_def(*file, base));
  auto info = add_world_file(*out.world, *file);
  if (!info) return std::unexpected(info.error());
  out.info = std::move(*info);
  return out;
}

}  // namespace vw
