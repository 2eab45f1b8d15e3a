#include "vw/world/world_file.hpp"

#include <algorithm>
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
#include <type_traits>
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

Result<std::int64_t> whole_in(const Where& w, const Json& j, const std::string& field,
                              std::int64_t lo, std::int64_t hi) {
  if (!j.is_number_integer() && !j.is_number_unsigned()) {
    return w.error(field, "expected a whole number, got " + describe(j));
  }
  const auto v = j.get<std::int64_t>();
  if (v < lo || v > hi || (j.is_number_unsigned() && j.get<std::uint64_t>() > std::uint64_t(hi))) {
    return w.error(field, "must be in " + std::to_string(lo) + ".." + std::to_string(hi) +
                              ", got " + j.dump());
  }
  return v;
}

Result<std::uint32_t> whole(const Where& w, const Json& obj, const char* key,
                            std::uint32_t fallback, std::uint32_t lo, std::uint32_t hi) {
  if (!obj.contains(key)) return fallback;
  auto v = whole_in(w, obj[key], key, lo, hi);
  if (!v) return std::unexpected(v.error());
  return static_cast<std::uint32_t>(*v);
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
  if (j.contains("rolling_resistance")) {
    auto v = in_range(w, j["rolling_resistance"], dotted(field, "rolling_resistance"), 0, 1);
    if (!v) return std::unexpected(v.error());
    m.rolling_resistance = *v;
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
// glTF scenes: every node with a mesh becomes a model. meshio reads the file node by node
// (vw::read_gltf_scene, the reader of vw::load_gltf); the models and their physics are made here.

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

Result<void> add_gltf_scene(const Where& file_where, const fs::path& path, WorldFile& out) {
  const std::string file_name = path.filename().string();
  const Where scene_where{file_where.prefix + ": gltf_scene \"" + file_name + "\""};
  std::error_code ec;
  if (!fs::is_regular_file(path, ec)) return scene_where.error("file not found: " + path.string());
  auto scene = read_gltf_scene(path.string());
  if (!scene) {
    std::string message = scene.error().message;  // "<path>: ...": the prefix names the file
    if (message.rfind(path.string() + ": ", 0) == 0) message.erase(0, path.string().size() + 2);
    return scene_where.error(message);
  }
  for (GltfMesh& m : scene->meshes) {  // a triangle with a repeated corner bounds nothing
    std::erase_if(m.mesh.triangles,
                  [](const Triangle& t) { return t[0] == t[1] || t[1] == t[2] || t[0] == t[2]; });
  }

  std::map<int, std::size_t> shared;  // scene mesh -> out.meshes index
  std::set<std::string> node_names;
  for (const GltfNode& node : scene->nodes) {
    const std::string name = node.name.empty() ? "node_" + std::to_string(node.index) : node.name;
    const Where w{scene_where.prefix + ": node \"" + name + "\""};
    Json extras = Json::object();
    if (!node.extras_json.empty()) {
      try {
        extras = Json::parse(node.extras_json);
      } catch (const Json::exception& e) {
        return w.error("extras", "not valid JSON: " + strip_json_exception(e.what()));
      }
    }
    if (auto ok = object_with(w, extras, "extras",
                              {"kind", "restitution", "friction", "rolling_resistance", "density",
                               "mass", "color", "velocity", "angular_velocity", "spawn"});
        !ok) {
      return std::unexpected(ok.error());
    }
    const bool spawn =
        extras.contains("spawn") && extras["spawn"].is_boolean() && extras["spawn"].get<bool>();
    if (extras.contains("spawn") && !extras["spawn"].is_boolean()) {
      return w.error("extras.spawn", "expected true or false, got " + describe(extras["spawn"]));
    }
    if (node.mesh < 0 && !spawn) continue;
    if (!node_names.insert(name).second) {
      return w.error("the node name is used twice (node names name the models; make them unique)");
    }
    auto parts = split(w, node.world);
    if (!parts) return std::unexpected(parts.error());
    if (spawn) {
      if (node.mesh >= 0) return w.error("extras.spawn", "a spawn point is a node without a mesh");
      out.spawns.push_back({name, parts->pose});
      continue;
    }
    const GltfMesh& source = scene->meshes[std::size_t(node.mesh)];
    if (source.mesh.triangles.empty()) {
      return w.error("mesh " + std::to_string(source.index) + ": has no triangles");
    }

    WorldFile::ModelEntry model;
    model.origin = w.prefix;
    model.def.name = name;
    model.def.kind = ModelKind::Stationary;
    model.def.pose = parts->pose;
    if (const auto& c = source.base_color) {
      model.def.material.color = pack_rgba((*c)[0], (*c)[1], (*c)[2], (*c)[3]);
    }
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
      if (!shared.contains(node.mesh)) {
        const std::string mesh_name =
            source.name.empty() ? "mesh_" + std::to_string(source.index) : source.name;
        shared.emplace(node.mesh, out.meshes.size());
        out.meshes.push_back({file_name + ":" + mesh_name, source.mesh, ShapeKind::Auto});
      }
      model.mesh = shared.at(node.mesh);
    } else {
      Mesh baked = source.mesh;
      for (Vec3& v : baked.vertices) v = Vec3(parts->baked * glm::dvec3(v));
      if (parts->mirrored) {
        for (Triangle& t : baked.triangles) std::swap(t[1], t[2]);
      }
      model.mesh = out.meshes.size();
      out.meshes.push_back({file_name + ":node:" + name, std::move(baked), ShapeKind::Auto});
    }
    out.models.push_back(std::move(model));
  }
  return {};
}

// ---------------------------------------------------------------------------------------------
// "solver": WorldDef fields a world file may set, each with the range it must lie in.

template <typename T>
struct SolverKey {
  const char* key;
  std::optional<T> WorldFile::Solver::*file;
  T WorldDef::*def;
  T lo, hi;
};
using SolverFields = WorldFile::Solver;
constexpr SolverKey<int> kSolverInts[] = {
    {"substeps", &SolverFields::substeps, &WorldDef::substeps, 1, 64},
    {"solve_iterations", &SolverFields::solve_iterations, &WorldDef::solve_iterations, 1, 64},
    {"relax_iterations", &SolverFields::relax_iterations, &WorldDef::relax_iterations, 0, 64},
};
constexpr SolverKey<float> kSolverFloats[] = {
    {"contact_hertz", &SolverFields::contact_hertz, &WorldDef::contact_hertz, 1, 1000},
    {"contact_damping", &SolverFields::contact_damping, &WorldDef::contact_damping, 0, 1000},
    {"max_push_speed", &SolverFields::max_push_speed, &WorldDef::max_push_speed, 0.01f, 100},
    {"restitution_threshold", &SolverFields::restitution_threshold,
     &WorldDef::restitution_threshold, 0, 100},
    {"sleep_time", &SolverFields::sleep_time, &WorldDef::sleep_time, 0, 3600},
    {"sleep_linear", &SolverFields::sleep_linear, &WorldDef::sleep_linear, 0, 10},
    {"sleep_angular", &SolverFields::sleep_angular, &WorldDef::sleep_angular, 0, 10},
    {"contact_margin", &SolverFields::contact_margin, &WorldDef::contact_margin, 0, 1},
    {"max_linear_speed", &SolverFields::max_linear_speed, &WorldDef::max_linear_speed, 1, 100},
};

void for_each_solver_key(auto&& f) {
  for (const auto& k : kSolverInts) f(k);
  for (const auto& k : kSolverFloats) f(k);
}

Result<WorldFile::Solver> read_solver(const Where& file, const Json& j) {
  if (!j.is_object()) return file.error("solver", "expected an object, got " + describe(j));
  std::string allowed;
  for_each_solver_key(
      [&](const auto& k) { allowed += (allowed.empty() ? "" : ", ") + std::string(k.key); });
  WorldFile::Solver out;
  for (const auto& item : j.items()) {  // no structured binding: clang-14 cannot capture one
    const std::string& key = item.key();
    const auto& value = item.value();
    const std::string field = "solver." + key;
    bool known = false;
    Result<void> ok;
    for_each_solver_key([&](const auto& k) {
      if (known || key != k.key) return;
      known = true;
      using T = std::decay_t<decltype(k.lo)>;
      auto v = [&]() {
        if constexpr (std::is_integral_v<T>)
          return whole_in(file, value, field, k.lo, k.hi);
        else
          return in_range(file, value, field, k.lo, k.hi);
      }();
      if (!v)
        ok = std::unexpected(v.error());
      else
        out.*k.file = static_cast<T>(*v);
    });
    if (!known) return file.error(field, "unknown key (allowed: " + allowed + ")");
    if (!ok) return std::unexpected(ok.error());
  }
  return out;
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
      if (auto ok = object_with(
              w, mat, "material",
              {"restitution", "friction", "rolling_resistance", "density", "mass", "color"});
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
  if (auto ok = object_with(file, j, "",
                            {"$schema", "version", "name", "gravity", "solver", "meshes", "models",
                             "spawns", "gltf_scene"});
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
  if (j.contains("solver")) {
    auto solver = read_solver(file, j["solver"]);
    if (!solver) return std::unexpected(solver.error());
    out.solver = *solver;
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
    if (auto ok = add_gltf_scene(file, resolve(base_dir, *file_name), out); !ok) {
      return std::unexpected(ok.error());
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
  std::string differs;
  for_each_solver_key([&](const auto& k) {
    const auto& set = file.solver.*k.file;
    if (differs.empty() && set && *set != world.def().*k.def) {
      differs = file.path + ": field \"solver." + k.key + "\": the world was created with " +
                show(world.def().*k.def) + ", the file sets " + show(*set) +
                "; create it from world_def(file) or use open_world_file";
    }
  });
  if (!differs.empty()) return fail(differs);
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
  for_each_solver_key([&](const auto& k) {
    if (const auto& set = file.solver.*k.file) base.*k.def = *set;
  });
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
