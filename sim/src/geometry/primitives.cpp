#include "vw/geometry/primitives.hpp"

#include <algorithm>
#include <cmath>
#include <string>
#include <unordered_map>
#include <utility>
#include <vector>

#include <glm/geometric.hpp>

namespace vw::primitives {

namespace {

// Keeps generated meshes well inside 32-bit half-edge indices and sane memory.
constexpr std::uint64_t kMaxTriangles = 64ull << 20;

Result<void> positive(const char* shape, const char* name, float value) {
  if (!std::isfinite(value) || value <= 0.0f) {
    return fail(std::string(shape) + ": " + name + " must be a positive finite number (got " +
                std::to_string(value) + ")");
  }
  return {};
}

Result<void> at_least(const char* shape, const char* name, std::uint32_t value,
                      std::uint32_t minimum) {
  if (value < minimum) {
    return fail(std::string(shape) + ": " + name + " must be at least " + std::to_string(minimum) +
                " (got " + std::to_string(value) + ")");
  }
  return {};
}

Result<void> not_too_big(const char* shape, std::uint64_t triangles) {
  if (triangles > kMaxTriangles) {
    return fail(std::string(shape) + ": the parameters give " + std::to_string(triangles) +
                " triangles; at most " + std::to_string(kMaxTriangles) + " are allowed");
  }
  return {};
}

// Surface of revolution about y from a profile (rho, y) that runs from a pole (rho = 0) at the
// top to a pole at the bottom. Angle phi runs so that z = -rho sin(phi), which makes the natural
// index order counter-clockwise from outside.
Mesh lathe(const std::vector<std::pair<double, double>>& profile, std::uint32_t segments) {
  Mesh m;
  const auto rings = static_cast<std::uint32_t>(profile.size() - 2);
  m.vertices.reserve(std::size_t{rings} * segments + 2);
  m.vertices.emplace_back(0.0f, static_cast<float>(profile.front().second), 0.0f);
  for (std::uint32_t i = 1; i + 1 < profile.size(); ++i) {
    const auto [rho, y] = profile[i];
    for (std::uint32_t j = 0; j < segments; ++j) {
      const double phi = 2.0 * 3.14159265358979323846 * j / segments;
      m.vertices.emplace_back(static_cast<float>(rho * std::cos(phi)), static_cast<float>(y),
                              static_cast<float>(-rho * std::sin(phi)));
    }
  }
  const auto south = static_cast<std::uint32_t>(m.vertices.size());
  m.vertices.emplace_back(0.0f, static_cast<float>(profile.back().second), 0.0f);
  auto ring = [&](std::uint32_t i, std::uint32_t j) { return 1 + i * segments + j % segments; };
  m.triangles.reserve(2 * std::size_t{segments} * rings);
  for (std::uint32_t j = 0; j < segments; ++j)
    m.triangles.push_back({0, ring(0, j), ring(0, j + 1)});
  for (std::uint32_t i = 0; i + 1 < rings; ++i) {
    for (std::uint32_t j = 0; j < segments; ++j) {
      m.triangles.push_back({ring(i, j), ring(i + 1, j), ring(i + 1, j + 1)});
      m.triangles.push_back({ring(i, j), ring(i + 1, j + 1), ring(i, j + 1)});
    }
  }
  for (std::uint32_t j = 0; j < segments; ++j) {
    m.triangles.push_back({south, ring(rings - 1, j + 1), ring(rings - 1, j)});
  }
  return m;
}

}  // namespace

Result<Mesh> box(Vec3 half_extents) {
  for (int a = 0; a < 3; ++a) {
    static const char* names[] = {"half_extents.x", "half_extents.y", "half_extents.z"};
    if (auto ok = positive("box", names[a], half_extents[a]); !ok)
      return std::unexpected(ok.error());
  }
  Mesh m;
  // Vertex i has x, y, z from bits 0, 1, 2 of i (0 = negative side).
  for (std::uint32_t i = 0; i < 8; ++i) {
    m.vertices.emplace_back((i & 1) ? half_extents.x : -half_extents.x,
                            (i & 2) ? half_extents.y : -half_extents.y,
                            (i & 4) ? half_extents.z : -half_extents.z);
  }
  const std::uint32_t quads[6][4] = {{1, 3, 7, 5}, {0, 4, 6, 2}, {2, 6, 7, 3},
                                     {0, 1, 5, 4}, {4, 5, 7, 6}, {0, 2, 3, 1}};
  for (const auto& q : quads) {
    m.triangles.push_back({q[0], q[1], q[2]});
    m.triangles.push_back({q[0], q[2], q[3]});
  }
  return m;
}

Result<Mesh> uv_sphere(float radius, std::uint32_t segments, std::uint32_t rings) {
  if (auto ok = positive("uv_sphere", "radius", radius); !ok) return std::unexpected(ok.error());
  if (auto ok = at_least("uv_sphere", "segments", segments, 3); !ok) {
    return std::unexpected(ok.error());
  }
  if (auto ok = at_least("uv_sphere", "rings", rings, 2); !ok) return std::unexpected(ok.error());
  if (auto ok = not_too_big("uv_sphere", 2ull * segments * rings); !ok) {
    return std::unexpected(ok.error());
  }
  std::vector<std::pair<double, double>> profile;
  for (std::uint32_t i = 0; i <= rings; ++i) {
    const double theta = 3.14159265358979323846 * i / rings;
    profile.emplace_back(i == 0 || i == rings ? 0.0 : radius * std::sin(theta),
                         radius * std::cos(theta));
  }
  return lathe(profile, segments);
}

Result<Mesh> ico_sphere(float radius, std::uint32_t subdivisions) {
  if (auto ok = positive("ico_sphere", "radius", radius); !ok) return std::unexpected(ok.error());
  if (subdivisions > 10) {
    return fail("ico_sphere: subdivisions must be at most 10 (got " + std::to_string(subdivisions) +
                ")");
  }
  const double t = (1.0 + std::sqrt(5.0)) / 2.0;
  std::vector<glm::dvec3> v = {{-1, t, 0}, {1, t, 0}, {-1, -t, 0}, {1, -t, 0},
                               {0, -1, t}, {0, 1, t}, {0, -1, -t}, {0, 1, -t},
                               {t, 0, -1}, {t, 0, 1}, {-t, 0, -1}, {-t, 0, 1}};
  std::vector<Triangle> tris = {{0, 11, 5}, {0, 5, 1},  {0, 1, 7},   {0, 7, 10}, {0, 10, 11},
                                {1, 5, 9},  {5, 11, 4}, {11, 10, 2}, {10, 7, 6}, {7, 1, 8},
                                {3, 9, 4},  {3, 4, 2},  {3, 2, 6},   {3, 6, 8},  {3, 8, 9},
                                {4, 9, 5},  {2, 4, 11}, {6, 2, 10},  {8, 6, 7},  {9, 8, 1}};
  for (auto& p : v) p = glm::normalize(p);
  for (std::uint32_t s = 0; s < subdivisions; ++s) {
    // Each edge's midpoint is made once and shared by the two triangles on it.
    std::unordered_map<std::uint64_t, std::uint32_t> midpoints;
    midpoints.reserve(tris.size() * 2);
    auto mid = [&](std::uint32_t a, std::uint32_t b) {
      const std::uint64_t key = (std::uint64_t{std::min(a, b)} << 32) | std::max(a, b);
      auto [it, inserted] = midpoints.try_emplace(key, static_cast<std::uint32_t>(v.size()));
      if (inserted) v.push_back(glm::normalize(v[a] + v[b]));
      return it->second;
    };
    std::vector<Triangle> finer;
    finer.reserve(tris.size() * 4);
    for (const Triangle& tri : tris) {
      const std::uint32_t ab = mid(tri[0], tri[1]), bc = mid(tri[1], tri[2]),
                          ca = mid(tri[2], tri[0]);
      finer.push_back({tri[0], ab, ca});
      finer.push_back({tri[1], bc, ab});
      finer.push_back({tri[2], ca, bc});
      finer.push_back({ab, bc, ca});
    }
    tris = std::move(finer);
  }
  Mesh m;
  m.vertices.reserve(v.size());
  for (const auto& p : v) m.vertices.emplace_back(glm::vec3(p * static_cast<double>(radius)));
  m.triangles = std::move(tris);
  return m;
}

Result<Mesh> cylinder(float radius, float half_height, std::uint32_t segments) {
  if (auto ok = positive("cylinder", "radius", radius); !ok) return std::unexpected(ok.error());
  if (auto ok = positive("cylinder", "half_height", half_height); !ok) {
    return std::unexpected(ok.error());
  }
  if (auto ok = at_least("cylinder", "segments", segments, 3); !ok) {
    return std::unexpected(ok.error());
  }
  if (auto ok = not_too_big("cylinder", 4ull * segments); !ok) return std::unexpected(ok.error());
  return lathe(
      {{0.0, half_height}, {radius, half_height}, {radius, -half_height}, {0.0, -half_height}},
      segments);
}

Result<Mesh> capsule(float radius, float half_height, std::uint32_t segments, std::uint32_t rings) {
  if (auto ok = positive("capsule", "radius", radius); !ok) return std::unexpected(ok.error());
  if (auto ok = positive("capsule", "half_height", half_height); !ok) {
    return std::unexpected(ok.error());
  }
  if (auto ok = at_least("capsule", "segments", segments, 3); !ok) {
    return std::unexpected(ok.error());
  }
  if (auto ok = at_least("capsule", "rings", rings, 1); !ok) return std::unexpected(ok.error());
  if (auto ok = not_too_big("capsule", 4ull * segments * (rings + 1)); !ok) {
    return std::unexpected(ok.error());
  }
  std::vector<std::pair<double, double>> profile;
  const double quarter = 3.14159265358979323846 / 2.0;
  for (std::uint32_t i = 0; i <= rings; ++i) {  // north pole down to the upper equator
    const double theta = quarter * i / rings;
    profile.emplace_back(i == 0 ? 0.0 : radius * std::sin(theta),
                         half_height + radius * std::cos(theta));
  }
  for (std::uint32_t i = 0; i <= rings; ++i) {  // lower equator down to the south pole
    const double theta = quarter + quarter * i / rings;
    profile.emplace_back(i == rings ? 0.0 : radius * std::sin(theta),
                         -half_height + radius * std::cos(theta));
  }
  return lathe(profile, segments);
}

Result<Mesh> torus(float major_radius, float minor_radius, std::uint32_t major_segments,
                   std::uint32_t minor_segments) {
  if (auto ok = positive("torus", "major_radius", major_radius); !ok) {
    return std::unexpected(ok.error());
  }
  if (auto ok = positive("torus", "minor_radius", minor_radius); !ok) {
    return std::unexpected(ok.error());
  }
  if (minor_radius >= major_radius) {
    return fail("torus: minor_radius (" + std::to_string(minor_radius) +
                ") must be smaller than major_radius (" + std::to_string(major_radius) +
                ") or the tube passes through itself");
  }
  if (auto ok = at_least("torus", "major_segments", major_segments, 3); !ok) {
    return std::unexpected(ok.error());
  }
  if (auto ok = at_least("torus", "minor_segments", minor_segments, 3); !ok) {
    return std::unexpected(ok.error());
  }
  if (auto ok = not_too_big("torus", 2ull * major_segments * minor_segments); !ok) {
    return std::unexpected(ok.error());
  }
  Mesh m;
  const double two_pi = 2.0 * 3.14159265358979323846;
  m.vertices.reserve(std::size_t{major_segments} * minor_segments);
  for (std::uint32_t i = 0; i < major_segments; ++i) {
    const double phi = two_pi * i / major_segments;
    for (std::uint32_t j = 0; j < minor_segments; ++j) {
      const double psi = two_pi * j / minor_segments;
      const double rho = major_radius + minor_radius * std::cos(psi);
      m.vertices.emplace_back(static_cast<float>(rho * std::cos(phi)),
                              static_cast<float>(minor_radius * std::sin(psi)),
                              static_cast<float>(-rho * std::sin(phi)));
    }
  }
  auto at = [&](std::uint32_t i, std::uint32_t j) {
    return (i % major_segments) * minor_segments + j % minor_segments;
  };
  m.triangles.reserve(2 * std::size_t{major_segments} * minor_segments);
  for (std::uint32_t i = 0; i < major_segments; ++i) {
    for (std::uint32_t j = 0; j < minor_segments; ++j) {
      m.triangles.push_back({at(i, j), at(i + 1, j), at(i + 1, j + 1)});
      m.triangles.push_back({at(i, j), at(i + 1, j + 1), at(i, j + 1)});
    }
  }
  return m;
}

Result<Mesh> plane(float half_x, float half_z, std::uint32_t subdivisions) {
  if (auto ok = positive("plane", "half_x", half_x); !ok) return std::unexpected(ok.error());
  if (auto ok = positive("plane", "half_z", half_z); !ok) return std::unexpected(ok.error());
  if (auto ok = at_least("plane", "subdivisions", subdivisions, 1); !ok) {
    return std::unexpected(ok.error());
  }
  if (auto ok = not_too_big("plane", 2ull * subdivisions * subdivisions); !ok) {
    return std::unexpected(ok.error());
  }
  Mesh m;
  const std::uint32_t n = subdivisions + 1;
  for (std::uint32_t i = 0; i < n; ++i) {
    for (std::uint32_t j = 0; j < n; ++j) {
      m.vertices.emplace_back(static_cast<float>(-half_x + 2.0 * half_x * i / subdivisions), 0.0f,
                              static_cast<float>(-half_z + 2.0 * half_z * j / subdivisions));
    }
  }
  for (std::uint32_t i = 0; i < subdivisions; ++i) {
    for (std::uint32_t j = 0; j < subdivisions; ++j) {
      const std::uint32_t a = i * n + j, b = a + 1, c = a + n + 1, d = a + n;
      m.triangles.push_back({a, b, c});  // (dz, 0) x (dx, dz) points along +y
      m.triangles.push_back({a, c, d});
    }
  }
  return m;
}

}  // namespace vw::primitives
