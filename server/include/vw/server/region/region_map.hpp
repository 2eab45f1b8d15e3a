#pragma once
// The region map (docs/OPERATIONS.md, "Regions"): one world split into named axis-aligned boxes
// on the ground plane (x, z), each served by its own vwserver. The boxes tile a rectangle: no
// overlaps, no gaps. A model belongs to the region containing its centre (pose.p); boxes are
// half-open ([min, max) on both axes) so a centre on a shared border belongs to exactly one, and
// a centre outside the tiled rectangle belongs to the nearest region (first in the file on a tie).
//
//   {"world": "large.json", "margin": 2.0,
//    "regions": [{"name": "west", "min": [-20, -20], "max": [0, 20]}, ...]}
//
// "world" is a world file relative to the map, or "scene" names a built-in one (default, large).

#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "vw/geometry/types.hpp"

namespace vw::server::region {

struct RegionBox {
  std::string name;           // [A-Za-z0-9_-]+: it is a NATS subject token
  Vec2 min{0.0f}, max{0.0f};  // (x, z), min < max on both axes

  bool contains(const Vec3& p) const {
    return p.x >= min.x && p.x < max.x && p.z >= min.y && p.z < max.y;
  }
  // Ground-plane distance from p to the box (0 inside or on its edge).
  float distance(const Vec3& p) const;
};

struct RegionMap {
  std::string path;        // the map file, for errors
  std::string world_file;  // resolved against the map's directory; empty with `scene`
  std::string scene;       // a built-in world when there is no world file
  float margin = 2.0f;     // m: border ghosts are models this close to a neighbour's box
  std::vector<RegionBox> regions;

  // Index of the named region, or an error naming the map and listing the names.
  Result<std::size_t> find(std::string_view name) const;
  // The region owning a model whose centre is at p (see the top of this file).
  std::size_t owner_of(const Vec3& p) const;
  // The other regions within `margin` of p (those that hold p as a border ghost).
  std::vector<std::size_t> near(std::size_t self, const Vec3& p) const;
  // Regions within `margin` of region `self` (edges or corners): where its ghosts may go.
  std::vector<std::size_t> neighbours(std::size_t self) const;
};

// Reads and checks the map: JSON, fields, names, boxes, overlaps and gaps. Every error names
// the file, the region and the field.
Result<RegionMap> read_region_map(const std::string& path);

}  // namespace vw::server::region
