#include "vw/server/region/region_map.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iterator>

#include <nlohmann/json.hpp>

namespace vw::server::region {
namespace {

using Json = nlohmann::ordered_json;

std::string show(float x) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.6g", static_cast<double>(x));
  return buf;
}

std::string show(const Vec2& v) {
  return "[" + show(v.x) + ", " + show(v.y) + "]";
}

bool valid_name(const std::string& name) {
  return !name.empty() && std::all_of(name.begin(), name.end(), [](char c) {
    return (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') || c == '_' ||
           c == '-';
  });
}

Result<void> only_keys(const std::string& where, const Json& j,
                       std::initializer_list<const char*> allowed) {
  for (const auto& item : j.items()) {
    const std::string& key = item.key();
    if (std::none_of(allowed.begin(), allowed.end(), [&](const char* a) { return key == a; })) {
      std::string names;
      for (const char* a : allowed) names += (names.empty() ? "" : ", ") + std::string(a);
      return fail(where + ": field \"" + key + "\": unknown key (allowed: " + names + ")");
    }
  }
  return {};
}

Result<Vec2> corner(const std::string& where, const Json& box, const char* field) {
  const std::string at = where + ": field \"" + field + "\": ";
  if (!box.contains(field)) return fail(at + "missing (give [x, z] in metres)");
  const Json& j = box[field];
  if (!j.is_array() || j.size() != 2 || !j[0].is_number() || !j[1].is_number()) {
    return fail(at + "expected [x, z], two numbers in metres, got " + j.dump());
  }
  const Vec2 v{j[0].get<float>(), j[1].get<float>()};
  if (!std::isfinite(v.x) || !std::isfinite(v.y)) return fail(at + "not finite: " + j.dump());
  return v;
}

Result<RegionBox> read_region(const std::string& path, const Json& j, std::size_t index) {
  std::string where = path + ": regions[" + std::to_string(index) + "]";
  if (!j.is_object()) return fail(where + ": expected an object with name, min and max");
  if (!j.contains("name") || !j["name"].is_string()) {
    return fail(where + ": field \"name\": missing or not a string");
  }
  RegionBox box;
  box.name = j["name"].get<std::string>();
  if (!valid_name(box.name)) {
    return fail(where + ": field \"name\": \"" + box.name +
                "\" is not a region name (letters, digits, '_' and '-' only: it is a NATS "
                "subject token)");
  }
  where = path + ": region \"" + box.name + "\"";
  if (auto k = only_keys(where, j, {"name", "min", "max"}); !k) return std::unexpected(k.error());
  auto lo = corner(where, j, "min");
  if (!lo) return std::unexpected(lo.error());
  auto hi = corner(where, j, "max");
  if (!hi) return std::unexpected(hi.error());
  if (!(lo->x < hi->x) || !(lo->y < hi->y)) {
    return fail(where + ": field \"max\": " + show(*hi) + " must exceed \"min\" " + show(*lo) +
                " on both x and z");
  }
  box.min = *lo;
  box.max = *hi;
  return box;
}

double overlap_area(const RegionBox& a, const RegionBox& b) {
  const double w = std::min(a.max.x, b.max.x) - std::max(a.min.x, b.min.x);
  const double h = std::min(a.max.y, b.max.y) - std::max(a.min.y, b.min.y);
  return w > 0 && h > 0 ? w * h : 0.0;
}

}  // namespace

float RegionBox::distance(const Vec3& p) const {
  const float dx = std::max({min.x - p.x, 0.0f, p.x - max.x});
  const float dz = std::max({min.y - p.z, 0.0f, p.z - max.y});
  return std::sqrt(dx * dx + dz * dz);
}

Result<std::size_t> RegionMap::find(std::string_view name) const {
  std::string names;
  for (std::size_t i = 0; i < regions.size(); ++i) {
    if (regions[i].name == name) return i;
    names += (names.empty() ? "" : ", ") + regions[i].name;
  }
  return fail("--region " + std::string(name) + ": " + path +
              " has no such region (it has: " + names + ")");
}

std::size_t RegionMap::owner_of(const Vec3& p) const {
  std::size_t best = 0;
  float best_distance = std::numeric_limits<float>::infinity();
  for (std::size_t i = 0; i < regions.size(); ++i) {
    if (regions[i].contains(p)) return i;
    const float d = regions[i].distance(p);
    if (d < best_distance) {
      best = i;
      best_distance = d;
    }
  }
  return best;
}

std::vector<std::size_t> RegionMap::near(std::size_t self, const Vec3& p) const {
  std::vector<std::size_t> out;
  for (std::size_t i = 0; i < regions.size(); ++i) {
    if (i != self && regions[i].distance(p) <= margin) out.push_back(i);
  }
  return out;
}

std::vector<std::size_t> RegionMap::neighbours(std::size_t self) const {
  std::vector<std::size_t> out;
  const RegionBox& s = regions[self];
  for (std::size_t i = 0; i < regions.size(); ++i) {
    if (i == self) continue;
    const RegionBox& o = regions[i];
    const float dx = std::max({s.min.x - o.max.x, 0.0f, o.min.x - s.max.x});
    const float dz = std::max({s.min.y - o.max.y, 0.0f, o.min.y - s.max.y});
    if (std::sqrt(dx * dx + dz * dz) <= margin) out.push_back(i);
  }
  return out;
}

Result<RegionMap> read_region_map(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return fail(path + ": cannot be opened for reading (is the --regions path right?)");
  const std::string text{std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
  Json j;
  try {
    j = Json::parse(text);
  } catch (const Json::exception& e) {
    return fail(path + ": not valid JSON: " + e.what());
  }
  if (!j.is_object()) return fail(path + ": expected a JSON object with \"world\" and \"regions\"");
  if (auto k = only_keys(path, j, {"$schema", "world", "scene", "margin", "regions"}); !k) {
    return std::unexpected(k.error());
  }
  RegionMap map;
  map.path = path;
  const bool has_world = j.contains("world"), has_scene = j.contains("scene");
  if (has_world == has_scene) {
    return fail(path + ": give exactly one of \"world\" (a world file, relative to the map) and " +
                "\"scene\" (default or large)");
  }
  if (has_world) {
    if (!j["world"].is_string() || j["world"].get<std::string>().empty()) {
      return fail(path + ": field \"world\": expected the path of a world file");
    }
    std::filesystem::path w = j["world"].get<std::string>();
    if (w.is_relative()) w = std::filesystem::path(path).parent_path() / w;
    map.world_file = w.lexically_normal().string();
    std::error_code ec;
    if (!std::filesystem::is_regular_file(map.world_file, ec)) {
      return fail(path + ": field \"world\": " + map.world_file + " is not a file");
    }
  } else {
    map.scene = j["scene"].is_string() ? j["scene"].get<std::string>() : "";
    if (map.scene != "default" && map.scene != "large") {
      return fail(path + ": field \"scene\": expected \"default\" or \"large\", got " +
                  j["scene"].dump());
    }
  }
  if (j.contains("margin")) {
    const Json& m = j["margin"];
    if (!m.is_number() || !(m.get<double>() >= 0.0) || m.get<double>() > 100.0) {
      return fail(path + ": field \"margin\": expected metres in 0..100, got " + m.dump());
    }
    map.margin = m.get<float>();
  }
  if (!j.contains("regions") || !j["regions"].is_array() || j["regions"].empty()) {
    return fail(path + ": field \"regions\": expected a non-empty array of {name, min, max}");
  }
  for (std::size_t i = 0; i < j["regions"].size(); ++i) {
    auto box = read_region(path, j["regions"][i], i);
    if (!box) return std::unexpected(box.error());
    for (const RegionBox& other : map.regions) {
      if (other.name == box->name) {
        return fail(path + ": region \"" + box->name + "\": field \"name\": used twice");
      }
      if (overlap_area(other, *box) > 0.0) {
        return fail(path + ": region \"" + box->name + "\" overlaps region \"" + other.name +
                    "\": boxes may share edges only");
      }
    }
    map.regions.push_back(std::move(*box));
  }
  // No overlaps, so the boxes tile their bounding rectangle exactly when the areas add up.
  Vec2 lo = map.regions[0].min, hi = map.regions[0].max;
  double area = 0.0;
  for (const RegionBox& r : map.regions) {
    lo = glm::min(lo, r.min);
    hi = glm::max(hi, r.max);
    area += static_cast<double>(r.max.x - r.min.x) * (r.max.y - r.min.y);
  }
  const double whole = static_cast<double>(hi.x - lo.x) * (hi.y - lo.y);
  if (whole - area > 1e-6 * whole) {
    return fail(path + ": the regions leave a gap of " + show(static_cast<float>(whole - area)) +
                " m^2 inside " + show(lo) + ".." + show(hi) +
                ": they must tile one rectangle (every point of the world in exactly one region)");
  }
  return map;
}

}  // namespace vw::server::region
