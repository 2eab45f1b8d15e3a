// World queries on Embree (raycast, line of sight, visibility, closest point, inside, overlap)
// against brute force over every triangle of every model, transformed by its pose, in double.
#include <algorithm>
#include <cmath>
#include <limits>
#include <optional>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include <gtest/gtest.h>
#include <glm/geometric.hpp>

#include "test_helpers.hpp"
#include "vw/geometry/mesh_check.hpp"
#include "vw/geometry/primitives.hpp"
#include "vw/world/world.hpp"

namespace {

using vw::ModelId;
using vw::ModelKind;
using vw::Pose;
using vw::Vec3;
using D3 = glm::dvec3;

constexpr float kInf = std::numeric_limits<float>::infinity();

vw::Mesh must(vw::Result<vw::Mesh> m) {
  EXPECT_TRUE(m.has_value()) << (m ? "" : m.error().message);
  return m ? std::move(*m) : vw::Mesh{};
}

template <class T>
T must(vw::Result<T> r) {
  EXPECT_TRUE(r.has_value()) << (r ? "" : r.error().message);
  return r ? *r : T{};
}

D3 d3(const Vec3& v) {
  return {v.x, v.y, v.z};
}

// Every triangle of every model in world coordinates: the brute-force reference.
struct WorldTri {
  ModelId model;
  std::uint32_t triangle;
  D3 a, b, c;
};

std::vector<WorldTri> world_triangles(const vw::World& w) {
  std::vector<WorldTri> out;
  for (ModelId id : w.models()) {
    const auto info = w.info(id);
    const vw::Mesh* mesh = w.mesh(info->mesh);
    for (std::uint32_t f = 0; f < mesh->triangles.size(); ++f) {
      const auto& t = mesh->triangles[f];
      out.push_back({id, f, d3(info->pose.apply(mesh->vertices[t[0]])),
                     d3(info->pose.apply(mesh->vertices[t[1]])),
                     d3(info->pose.apply(mesh->vertices[t[2]]))});
    }
  }
  return out;
}

bool skipped(const std::vector<ModelId>& ignore, ModelId id) {
  return std::find(ignore.begin(), ignore.end(), id) != ignore.end();
}

// Möller-Trumbore, two-sided; `slack` widens the triangle (negative barycentrics allowed).
std::optional<double> ray_triangle(const D3& o, const D3& d, const WorldTri& t, double slack,
                                   double* min_bary = nullptr) {
  const D3 e1 = t.b - t.a, e2 = t.c - t.a, p = glm::cross(d, e2);
  const double det = glm::dot(e1, p);
  if (std::fabs(det) < 1e-18) return std::nullopt;
  const D3 s = o - t.a;
  const double u = glm::dot(s, p) / det;
  const D3 q = glm::cross(s, e1);
  const double v = glm::dot(d, q) / det;
  if (u < -slack || v < -slack || u + v > 1 + slack) return std::nullopt;
  if (min_bary) *min_bary = std::min({u, v, 1 - u - v});
  return glm::dot(e2, q) / det;
}

struct BruteHit {
  const WorldTri* tri = nullptr;
  double t = 0;
  double min_bary = 0;  // how far inside its triangle the hit is (0: on an edge)
};

BruteHit brute_ray(const std::vector<WorldTri>& tris, const D3& o, const D3& d, double tnear,
                   double tfar, const std::vector<ModelId>& ignore = {}) {
  BruteHit best;
  best.t = tfar;
  for (const WorldTri& t : tris) {
    if (skipped(ignore, t.model)) continue;
    double bary = 0;
    const auto hit = ray_triangle(o, d, t, 0.0, &bary);
    if (hit && *hit >= tnear && *hit <= best.t) {
      if (best.tri && *hit == best.t) continue;
      best = {&t, *hit, bary};
    }
  }
  return best;
}

// Independent of the implementation's Ericson routine: the plane projection when it falls
// inside, else the nearest of the three edges.
D3 closest_on_segment(const D3& p, const D3& a, const D3& b) {
  const D3 ab = b - a;
  const double t = std::clamp(glm::dot(p - a, ab) / glm::dot(ab, ab), 0.0, 1.0);
  return a + t * ab;
}

D3 closest_on_triangle(const D3& p, const WorldTri& t) {
  const D3 n = glm::normalize(glm::cross(t.b - t.a, t.c - t.a));
  const D3 q = p - glm::dot(p - t.a, n) * n;
  const double area = glm::dot(glm::cross(t.b - t.a, t.c - t.a), n);
  const double u = glm::dot(glm::cross(t.c - t.b, q - t.b), n) / area;
  const double v = glm::dot(glm::cross(t.a - t.c, q - t.c), n) / area;
  if (u >= 0 && v >= 0 && u + v <= 1) return q;
  D3 best = closest_on_segment(p, t.a, t.b);
  for (const D3& c : {closest_on_segment(p, t.b, t.c), closest_on_segment(p, t.c, t.a)}) {
    if (glm::length(c - p) < glm::length(best - p)) best = c;
  }
  return best;
}

const WorldTri* find_tri(const std::vector<WorldTri>& tris, ModelId id, std::uint32_t f) {
  for (const WorldTri& t : tris) {
    if (t.model == id && t.triangle == f) return &t;
  }
  return nullptr;
}

// Occlusion rays skip min(1e-4 d, 1 mm) at both ends (as the implementation documents).
float margin(float d) {
  return std::min(d * 1e-4f, 1e-3f);
}

// A room of stationary models plus dynamic boxes and spheres and kinematic tori, at random
// poses (overlapping freely: queries do not care).
struct Scene {
  vw::World w;
  vw::MeshId box, sphere, torus, plane, big_box;
  std::vector<ModelId> stationary, movable;

  explicit Scene(std::uint32_t seed, int n_stationary = 20, int n_movable = 60) {
    box = must(w.add_mesh("box", must(vw::primitives::box({0.5f, 0.5f, 0.5f}))));
    sphere = must(w.add_mesh("sphere", must(vw::primitives::ico_sphere(0.6f, 2))));
    torus = must(w.add_mesh("torus", must(vw::primitives::torus(0.8f, 0.25f, 16, 8))));
    plane = must(w.add_mesh("floor", must(vw::primitives::plane(12.0f, 12.0f, 4))));
    big_box = must(w.add_mesh("wall", must(vw::primitives::box({3.0f, 1.5f, 0.2f}))));
    std::mt19937 rng(seed);
    stationary.push_back(
        add("floor", plane, ModelKind::Stationary, Pose::translation({0, -10, 0})));
    for (int i = 0; i < n_stationary; ++i) {
      const vw::MeshId m = i % 2 ? box : big_box;
      stationary.push_back(add(name('s', i), m, ModelKind::Stationary, vwtest::random_pose(rng)));
    }
    for (int i = 0; i < n_movable; ++i) {
      const vw::MeshId m = i % 3 == 0 ? box : i % 3 == 1 ? sphere : torus;
      const ModelKind k = i % 3 == 2 ? ModelKind::Kinematic : ModelKind::Dynamic;
      movable.push_back(add(name('d', i), m, k, vwtest::random_pose(rng)));
    }
    w.commit();
  }

  // Appended, not "s" + to_string(i): GCC 12's -Wrestrict misfires on the latter at -O3.
  static std::string name(char prefix, int i) {
    std::string n(1, prefix);
    n.append(std::to_string(i));
    return n;
  }

  ModelId add(const std::string& model_name, vw::MeshId mesh, ModelKind kind, const Pose& pose) {
    vw::ModelDef def;
    def.name = model_name;
    def.mesh = mesh;
    def.kind = kind;
    def.pose = pose;
    return must(w.add_model(def));
  }
};

// Compares one raycast with brute force; grazing hits (on an edge, where float and double may
// disagree about which side the ray passes) are counted instead of failed.
void check_ray(const vw::World& w, const std::vector<WorldTri>& tris, const Vec3& o,
               const Vec3& dir, float max_d, const std::vector<ModelId>& ignore, int& grazing) {
  const auto hit = w.raycast(o, dir, max_d, {ignore});
  const D3 od = d3(o), dd = glm::normalize(d3(dir));
  const BruteHit ref = brute_ray(tris, od, dd, 0.0, max_d, ignore);
  const double tol = 1e-4 * std::max(1.0, ref.t);
  if (!hit && !ref.tri) return;
  if (!hit || !ref.tri) {
    // A miss on one side only: fine only if the ray grazes an edge.
    bool graze = ref.tri && ref.min_bary < 1e-4;
    if (hit) {
      const WorldTri* t = find_tri(tris, hit->model, hit->triangle);
      graze = t && ray_triangle(od, dd, *t, 1e-4).has_value();
    }
    ASSERT_TRUE(graze) << "hit on one side only at origin (" << o.x << "," << o.y << "," << o.z
                       << ")";
    ++grazing;
    return;
  }
  const WorldTri* ours = find_tri(tris, hit->model, hit->triangle);
  ASSERT_NE(ours, nullptr);
  if (std::fabs(hit->distance - ref.t) > tol) {
    ASSERT_LT(ref.min_bary, 1e-4) << "distance " << hit->distance << " vs " << ref.t;
    ++grazing;
    return;
  }
  if (hit->model != ref.tri->model || hit->triangle != ref.tri->triangle) {
    // A tie (shared edge, coincident faces): our triangle must be hit at the same distance.
    const auto t = ray_triangle(od, dd, *ours, 1e-4);
    ASSERT_TRUE(t.has_value());
    ASSERT_NEAR(*t, ref.t, tol);
  }
  const D3 n = glm::normalize(glm::cross(ours->b - ours->a, ours->c - ours->a));
  EXPECT_NEAR(glm::length(hit->normal), 1.0f, 1e-5f);
  EXPECT_NEAR(hit->normal.x, n.x, 1e-4);
  EXPECT_NEAR(hit->normal.y, n.y, 1e-4);
  EXPECT_NEAR(hit->normal.z, n.z, 1e-4);
  const D3 p = od + dd * ref.t;
  EXPECT_NEAR(hit->point.x, p.x, 2 * tol);
  EXPECT_NEAR(hit->point.y, p.y, 2 * tol);
  EXPECT_NEAR(hit->point.z, p.z, 2 * tol);
}

std::vector<std::pair<Vec3, Vec3>> random_rays(std::mt19937& rng, int n) {
  std::vector<std::pair<Vec3, Vec3>> rays;
  for (int i = 0; i < n; ++i) {
    Vec3 d = vwtest::random_vec(rng, 1.0f);
    if (glm::length(d) < 1e-3f) d = {0.3f, 0.4f, 0.5f};
    rays.emplace_back(vwtest::random_vec(rng, 12.0f), d);
  }
  return rays;
}

TEST(WorldQueries, RaycastMatchesBruteForce) {
  Scene s(1);
  const auto tris = world_triangles(s.w);
  std::mt19937 rng(11);
  int grazing = 0, hits = 0;
  const auto rays = random_rays(rng, 3000);
  for (const auto& [o, d] : rays) {
    check_ray(s.w, tris, o, d, 40.0f, {}, grazing);
    if (::testing::Test::HasFatalFailure()) return;
    hits += s.w.raycast(o, d, 40.0f).has_value();
  }
  EXPECT_GT(hits, 800);  // the scene is busy enough to test something
  EXPECT_LE(grazing, 10);
}

TEST(WorldQueries, RaycastRespectsMaxDistanceAndBadInput) {
  Scene s(2, 0, 0);
  const ModelId b = s.add("b", s.box, ModelKind::Dynamic, Pose::translation({0, 0, -5}));
  s.w.commit();
  const auto hit = s.w.raycast({0, 0, 0}, {0, 0, -2}, 10.0f);  // direction need not be unit
  ASSERT_TRUE(hit);
  EXPECT_EQ(hit->model, b);
  EXPECT_NEAR(hit->distance, 4.5f, 1e-5f);
  EXPECT_TRUE(vwtest::near_vec(hit->normal, {0, 0, 1}, 1e-6f));
  EXPECT_FALSE(s.w.raycast({0, 0, 0}, {0, 0, -1}, 4.4f));
  EXPECT_FALSE(s.w.raycast({0, 0, 0}, {0, 0, 0}, 10.0f));
  EXPECT_FALSE(s.w.raycast({0, 0, 0}, {0, 0, -1}, -1.0f));
  EXPECT_FALSE(s.w.raycast({0, std::nanf(""), 0}, {0, 0, -1}, 10.0f));
  // From inside, the back face is hit; the normal stays the triangle's front (outward) side.
  const auto back = s.w.raycast({0, 0, -5}, {0, 0, 1}, 10.0f);
  ASSERT_TRUE(back);
  EXPECT_NEAR(back->distance, 0.5f, 1e-5f);
  EXPECT_TRUE(vwtest::near_vec(back->normal, {0, 0, 1}, 1e-6f));
}

// The pose -> Embree instance conversion, through rays: a point on a face in the model frame,
// posed by Pose::apply, is where the ray hits; the face normal is posed by the rotation.
TEST(WorldQueries, InstanceTransformMatchesPoseApply) {
  Scene s(3, 0, 0);
  const ModelId dyn = s.add("dyn", s.box, ModelKind::Dynamic, Pose::identity());
  const ModelId kin = s.add("kin", s.box, ModelKind::Kinematic, Pose::identity());
  std::mt19937 rng(33);
  std::uniform_real_distribution<float> u(-0.45f, 0.45f);
  for (int i = 0; i < 500; ++i) {
    const ModelId id = i % 2 ? dyn : kin;
    const Pose pose = vwtest::random_pose(rng);
    ASSERT_TRUE(s.w.set_pose(id, pose));
    ASSERT_TRUE(s.w.set_pose(i % 2 ? kin : dyn, Pose::translation({100, 0, 0})));
    s.w.commit();
    const Vec3 local(0.5f, u(rng), u(rng));
    const Vec3 target = pose.apply(local);
    const Vec3 from = pose.apply(local + Vec3(2, 0.1f, -0.2f));
    const std::vector<ModelId> floor{s.stationary[0]};
    const auto hit = s.w.raycast(from, target - from, 10.0f, {floor});
    ASSERT_TRUE(hit);
    EXPECT_EQ(hit->model, id);
    EXPECT_TRUE(vwtest::near_vec(hit->point, target, 1e-4f));
    EXPECT_TRUE(vwtest::near_vec(hit->normal, pose.apply_direction({1, 0, 0}), 1e-5f));
  }
}

TEST(WorldQueries, IgnoreFilterGivesTheNextHit) {
  Scene s(4);
  const auto tris = world_triangles(s.w);
  std::mt19937 rng(44);
  int grazing = 0, checked = 0;
  for (const auto& [o, d] : random_rays(rng, 1500)) {
    const auto first = s.w.raycast(o, d, 40.0f);
    if (!first) continue;
    std::vector<ModelId> ignore{first->model};
    check_ray(s.w, tris, o, d, 40.0f, ignore, grazing);
    if (::testing::Test::HasFatalFailure()) return;
    const auto second = s.w.raycast(o, d, 40.0f, {ignore});
    if (second) {
      EXPECT_NE(second->model, first->model);
      EXPECT_GE(second->distance, first->distance - 1e-4f);
      ignore.push_back(second->model);
      check_ray(s.w, tris, o, d, 40.0f, ignore, grazing);
      if (::testing::Test::HasFatalFailure()) return;
    }
    ++checked;
  }
  EXPECT_GT(checked, 400);
  EXPECT_LE(grazing, 10);
}

// stationary_only: every query answers as if each movable model were ignored (raycast,
// line_of_sight and closest_point once ignored it; visibility alone honoured it).
TEST(WorldQueries, StationaryOnlyIgnoresEveryMovableModel) {
  Scene s(7);
  const vw::QueryFilter only{{}, true};
  const vw::QueryFilter skip_movable{s.movable, false};
  std::mt19937 rng(47);
  int hits = 0, movable_first = 0, blocked = 0, closest = 0;
  for (const auto& [o, d] : random_rays(rng, 1500)) {
    const auto a = s.w.raycast(o, d, 40.0f, only);
    const auto b = s.w.raycast(o, d, 40.0f, skip_movable);
    ASSERT_EQ(a.has_value(), b.has_value());
    if (a) {
      EXPECT_EQ(a->model, b->model);
      EXPECT_EQ(a->triangle, b->triangle);
      EXPECT_FLOAT_EQ(a->distance, b->distance);
      EXPECT_EQ(s.w.info(a->model)->kind, ModelKind::Stationary);
      ++hits;
    }
    const auto any = s.w.raycast(o, d, 40.0f);
    movable_first += any && s.w.info(any->model)->kind != ModelKind::Stationary;
    const Vec3 to = o + glm::normalize(d) * 12.0f;
    const bool clear = s.w.line_of_sight(o, to, only);
    EXPECT_EQ(clear, s.w.line_of_sight(o, to, skip_movable));
    blocked += clear && !s.w.line_of_sight(o, to);
    const auto ca = s.w.closest_point(o, 6.0f, only);
    const auto cb = s.w.closest_point(o, 6.0f, skip_movable);
    ASSERT_EQ(ca.has_value(), cb.has_value());
    if (ca) {
      EXPECT_EQ(ca->model, cb->model);
      EXPECT_FLOAT_EQ(ca->distance, cb->distance);
      ++closest;
    }
  }
  // The scene makes the filter matter: movable models are often in the way.
  EXPECT_GT(hits, 200);
  EXPECT_GT(movable_first, 50);
  EXPECT_GT(blocked, 50);
  EXPECT_GT(closest, 200);
}

TEST(WorldQueries, LineOfSightAndVisibilityMatchBruteForce) {
  Scene s(5);
  const auto tris = world_triangles(s.w);
  std::mt19937 rng(55);
  const std::vector<ModelId> none;
  const std::vector<ModelId> ignore{s.movable[0], s.movable[1], s.stationary[1]};
  for (const auto* filter : {&none, &ignore}) {
    const Vec3 eye = vwtest::random_vec(rng, 8.0f);
    std::vector<Vec3> targets;
    for (int i = 0; i < 2000; ++i) targets.push_back(vwtest::random_vec(rng, 12.0f));
    targets.push_back(eye);  // the eye sees itself
    std::vector<std::uint8_t> out(targets.size(), 7);
    s.w.visibility(eye, targets, out, {*filter});
    int blocked = 0, grazing = 0;
    for (std::size_t i = 0; i < targets.size(); ++i) {
      const bool los = s.w.line_of_sight(eye, targets[i], {*filter});
      ASSERT_EQ(out[i], los ? 1 : 0) << "visibility and line_of_sight disagree at " << i;
      const D3 d = d3(targets[i]) - d3(eye);
      const double dist = glm::length(d);
      if (dist == 0) {
        EXPECT_TRUE(los);
        continue;
      }
      const float m = margin(static_cast<float>(dist));
      const BruteHit ref = brute_ray(tris, d3(eye), d / dist, m, dist - m, *filter);
      if (los == !ref.tri) {
        blocked += !los;
        continue;
      }
      // Disagreement only where the segment grazes an edge or ends on a surface.
      const bool explained =
          (ref.tri && ref.min_bary < 1e-4) ||
          (ref.tri && (ref.t - m < 1e-4 || dist - m - ref.t < 1e-4)) ||
          (!ref.tri && brute_ray(tris, d3(eye), d / dist, m - 1e-4, dist - m + 1e-4, *filter).tri);
      bool graze = explained;
      if (!graze && los == false) {
        for (const WorldTri& t : tris) {
          if (skipped(*filter, t.model)) continue;
          const auto h = ray_triangle(d3(eye), d / dist, t, 1e-4);
          if (h && *h >= m && *h <= dist - m) graze = true;
        }
      }
      ASSERT_TRUE(graze) << "line of sight " << los << " vs brute force at target " << i;
      ++grazing;
    }
    EXPECT_GT(blocked, 100);
    EXPECT_LE(grazing, 10);
  }
  // A target on a surface is visible from outside; one behind it is not.
  Scene t(6, 0, 0);
  t.add("wall", t.box, ModelKind::Stationary, Pose::translation({0, 0, -3}));
  t.w.commit();
  EXPECT_TRUE(t.w.line_of_sight({0, 0, 0}, {0, 0, -2.5f}));
  EXPECT_FALSE(t.w.line_of_sight({0, 0, 0}, {0, 0, -3.6f}));
  EXPECT_TRUE(t.w.line_of_sight({0, 0, 0}, {0, 0, 0}));
}

TEST(WorldQueries, ClosestPointMatchesBruteForce) {
  Scene s(7);
  const auto tris = world_triangles(s.w);
  std::mt19937 rng(77);
  std::uniform_real_distribution<float> radius(0.05f, 3.0f);
  int found = 0;
  for (int i = 0; i < 1500; ++i) {
    const Vec3 p = vwtest::random_vec(rng, 12.0f);
    const float r = i % 5 == 0 ? kInf : radius(rng);
    std::vector<ModelId> ignore;
    if (i % 4 == 0)
      ignore = {s.movable[static_cast<std::size_t>(i) % s.movable.size()],
                s.stationary[static_cast<std::size_t>(i) % s.stationary.size()]};
    const auto cp = s.w.closest_point(p, r, {ignore});
    double best = kInf;
    const WorldTri* best_tri = nullptr;
    for (const WorldTri& t : tris) {
      if (skipped(ignore, t.model)) continue;
      const double d = glm::length(closest_on_triangle(d3(p), t) - d3(p));
      if (d < best) {
        best = d;
        best_tri = &t;
      }
    }
    const double tol = 1e-4 * std::max(1.0, best);
    if (best > r + tol) {
      EXPECT_FALSE(cp) << "found a point beyond the radius";
      continue;
    }
    if (best > r - tol && !cp) continue;  // on the boundary of the search
    ASSERT_TRUE(cp) << "nothing found within " << r << ", brute force " << best;
    ++found;
    EXPECT_NEAR(cp->distance, best, tol);
    EXPECT_FALSE(skipped(ignore, cp->model));
    const WorldTri* ours = find_tri(tris, cp->model, cp->triangle);
    ASSERT_NE(ours, nullptr);
    if (ours != best_tri) {  // a tie: our triangle is as near
      EXPECT_NEAR(glm::length(closest_on_triangle(d3(p), *ours) - d3(p)), best, tol);
    }
    // The point is on our triangle and at the reported distance.
    EXPECT_NEAR(glm::length(closest_on_triangle(d3(cp->point), *ours) - d3(cp->point)), 0, tol);
    EXPECT_NEAR(glm::length(cp->point - p), cp->distance, tol);
  }
  EXPECT_GT(found, 500);
}

TEST(WorldQueries, ClosestPointTieBreaksOnSlotThenTriangle) {
  Scene s(8, 0, 0);
  // The same box twice at the same place: every distance ties between the two models.
  const ModelId a = s.add("a", s.box, ModelKind::Kinematic, Pose::translation({1, 2, 3}));
  const ModelId b = s.add("b", s.box, ModelKind::Stationary, Pose::translation({1, 2, 3}));
  s.w.commit();
  for (int i = 0; i < 20; ++i) {
    const auto cp = s.w.closest_point({1.7f, 2.1f + 0.01f * static_cast<float>(i), 3.2f}, kInf);
    ASSERT_TRUE(cp);
    EXPECT_EQ(cp->model, a);
    EXPECT_NEAR(cp->distance, 0.2f, 1e-5f);
  }
  // The corner: all three faces' triangles tie; the lowest triangle index wins, every time.
  const auto corner = s.w.closest_point({2, 3, 4}, kInf);
  ASSERT_TRUE(corner);
  const auto again = s.w.closest_point({2, 3, 4}, kInf);
  EXPECT_EQ(corner->model, again->model);
  EXPECT_EQ(corner->triangle, again->triangle);
  const vw::Mesh* mesh = s.w.mesh(s.box);
  std::uint32_t lowest = 99;
  for (std::uint32_t f = 0; f < mesh->triangles.size(); ++f) {
    for (auto v : mesh->triangles[f]) {
      if (mesh->vertices[v] == Vec3(0.5f)) lowest = std::min(lowest, f);
    }
  }
  EXPECT_EQ(corner->triangle, lowest);
  const std::vector<ModelId> ignore{a};
  EXPECT_EQ(s.w.closest_point({2, 3, 4}, kInf, {ignore})->model, b);
  EXPECT_FALSE(s.w.closest_point({2, 3, 4}, 0.5f));
}

TEST(WorldQueries, InsideMatchesWindingNumber) {
  Scene s(9);
  std::mt19937 rng(99);
  std::uniform_real_distribution<float> u(-1.5f, 1.5f);
  int in = 0, total = 0;
  for (ModelId id : s.w.models()) {
    const auto info = s.w.info(id);
    if (!s.w.mesh_coherent(info->mesh)) continue;
    const vw::Mesh* mesh = s.w.mesh(info->mesh);
    vw::Mesh posed = *mesh;
    Vec3 hi(0.0f);
    for (auto& v : posed.vertices) {
      hi = glm::max(hi, glm::abs(v));
      v = info->pose.apply(v);
    }
    for (int i = 0; i < 60; ++i) {
      const Vec3 p = info->pose.apply(Vec3(u(rng), u(rng), u(rng)) * hi);
      const auto ref = vw::point_inside(posed, p);
      if (!ref) continue;
      const auto r = s.w.inside(id, p);
      ASSERT_TRUE(r) << r.error().message;
      ASSERT_EQ(*r, *ref) << info->name << " at (" << p.x << ", " << p.y << ", " << p.z << ")";
      in += *ref;
      ++total;
    }
  }
  EXPECT_GT(in, total / 10);
  EXPECT_LT(in, total);
}

TEST(WorldQueries, InsideGrazingEdgesAndVertices) {
  Scene s(10, 0, 0);
  const ModelId b = s.add("b", s.box, ModelKind::Dynamic, Pose::identity());
  s.w.commit();
  // Points on the box's diagonals and axes, where rays may pass through edges and vertices.
  for (float t : {-0.9f, -0.4f, 0.0f, 0.3f, 0.49f, 0.51f, 0.8f}) {
    for (const Vec3& dir : {Vec3(1, 1, 1), Vec3(1, 0, 0), Vec3(1, 1, 0), Vec3(0, -1, 1)}) {
      const Vec3 p = t * dir;
      const bool expect = std::fabs(p.x) < 0.5f && std::fabs(p.y) < 0.5f && std::fabs(p.z) < 0.5f;
      EXPECT_EQ(*s.w.inside(b, p), expect) << t;
    }
  }
}

TEST(WorldQueries, InsideErrors) {
  Scene s(11, 0, 0);
  const ModelId floor = s.stationary[0];
  const auto r = s.w.inside(floor, {0, -10.5f, 0});
  ASSERT_FALSE(r);
  EXPECT_NE(r.error().message.find("floor"), std::string::npos) << r.error().message;
  EXPECT_NE(r.error().message.find("not coherent"), std::string::npos) << r.error().message;
  EXPECT_FALSE(s.w.inside(ModelId{}, {0, 0, 0}));
  EXPECT_FALSE(s.w.inside(ModelId{77, 1}, {0, 0, 0}));
  const ModelId b = s.add("b", s.box, ModelKind::Dynamic, Pose::identity());
  ASSERT_TRUE(s.w.remove_model(b));
  const auto stale = s.w.inside(b, {0, 0, 0});
  ASSERT_FALSE(stale);
  EXPECT_NE(stale.error().message.find("not a live model"), std::string::npos);
}

// Exact reference for overlap: any pair of triangles intersecting, or one inside the other.
bool brute_overlap(const vw::World& w, ModelId a, ModelId b) {
  const auto tris = world_triangles(w);
  std::vector<const WorldTri*> ta, tb;
  for (const WorldTri& t : tris) {
    if (t.model == a) ta.push_back(&t);
    if (t.model == b) tb.push_back(&t);
  }
  auto v = [](const D3& x) { return Vec3(x); };
  for (const WorldTri* x : ta) {
    for (const WorldTri* y : tb) {
      if (vw::triangles_intersect(v(x->a), v(x->b), v(x->c), v(y->a), v(y->b), v(y->c))) {
        return true;
      }
    }
  }
  auto posed = [&](ModelId id) {
    const auto info = w.info(id);
    vw::Mesh m = *w.mesh(info->mesh);
    for (auto& p : m.vertices) p = info->pose.apply(p);
    return m;
  };
  const vw::Mesh ma = posed(a), mb = posed(b);
  return vw::point_inside(mb, ma.vertices[0]).value_or(false) ||
         vw::point_inside(ma, mb.vertices[0]).value_or(false);
}

TEST(WorldQueries, OverlapOfBoxes) {
  Scene s(12, 0, 0);
  const ModelId a = s.add("a", s.box, ModelKind::Stationary, Pose::identity());
  const ModelId b = s.add("b", s.box, ModelKind::Dynamic, Pose::translation({0.9f, 0, 0}));
  s.w.commit();
  EXPECT_TRUE(*s.w.overlap(a, b));
  EXPECT_TRUE(*s.w.overlap(b, a));
  ASSERT_TRUE(s.w.set_pose(b, Pose::translation({1.5f, 0, 0})));
  EXPECT_FALSE(*s.w.overlap(a, b));
  // Sharing the face x = 0.5 exactly: closed triangles touch, which counts as overlap.
  ASSERT_TRUE(s.w.set_pose(b, Pose::translation({1.0f, 0.2f, 0.1f})));
  EXPECT_TRUE(*s.w.overlap(a, b));

  // Rotated 45 degrees about z and placed on the diagonal: the boxes' bounding boxes overlap,
  // the boxes themselves are 0.02 apart, then 0.02 into each other.
  const vw::Quat q = vw::from_unit_axis_angle({0, 0, 1}, vw::kPi / 4);
  const float reach = 0.5f + 0.5f * std::sqrt(2.0f);  // along the diagonal, both boxes
  for (float gap : {0.02f, -0.02f}) {
    const float d = (reach + gap) / std::sqrt(2.0f);
    ASSERT_TRUE(s.w.set_pose(b, {q, {d, d, 0}}));
    EXPECT_EQ(*s.w.overlap(a, b), gap < 0) << "gap " << gap;
    EXPECT_EQ(*s.w.overlap(a, b), brute_overlap(s.w, a, b));
  }

  // Wholly inside a bigger box: no triangles cross, still an overlap (both orders).
  const vw::MeshId big = must(s.w.add_mesh("big", must(vw::primitives::box({2, 2, 2}))));
  const ModelId c = s.add("c", big, ModelKind::Kinematic, Pose::translation({0.3f, 0, 0}));
  ASSERT_TRUE(s.w.set_pose(
      b, {vw::from_unit_axis_angle(glm::normalize(Vec3(1, 2, 3)), 0.7f), {0.5f, -0.4f, 0.2f}}));
  EXPECT_TRUE(*s.w.overlap(b, c));
  EXPECT_TRUE(*s.w.overlap(c, b));
  EXPECT_TRUE(*s.w.overlap(a, c));

  EXPECT_FALSE(s.w.overlap(a, a));
  EXPECT_FALSE(s.w.overlap(a, ModelId{}));
}

TEST(WorldQueries, OverlapMatchesBruteForce) {
  Scene s(13, 0, 0);
  const ModelId a = s.add("a", s.box, ModelKind::Dynamic, Pose::identity());
  const ModelId b = s.add("b", s.sphere, ModelKind::Dynamic, Pose::identity());
  const ModelId t = s.add("t", s.torus, ModelKind::Kinematic, Pose::identity());
  const ModelId f = s.stationary[0];  // the open floor: triangles only, no inside
  std::mt19937 rng(131);
  int yes = 0, no = 0;
  for (int i = 0; i < 300; ++i) {
    for (ModelId id : {a, b, t}) {
      Pose p = vwtest::random_pose(rng);
      p.p *= 0.15f;
      if (id == t) p.p.y -= 10.0f * static_cast<float>(i % 2);  // near the floor half the time
      ASSERT_TRUE(s.w.set_pose(id, p));
    }
    for (auto [x, y] : {std::pair{a, b}, std::pair{a, t}, std::pair{b, t}, std::pair{t, f}}) {
      const bool ours = *s.w.overlap(x, y);
      ASSERT_EQ(ours, brute_overlap(s.w, x, y)) << "trial " << i;
      ours ? ++yes : ++no;
    }
  }
  EXPECT_GT(yes, 100);
  EXPECT_GT(no, 100);
}

TEST(WorldQueries, CommitFollowsMovesAndRemovals) {
  Scene s(14, 0, 0);
  const ModelId a = s.add("a", s.box, ModelKind::Kinematic, Pose::translation({0, 0, -5}));
  const ModelId b = s.add("b", s.box, ModelKind::Stationary, Pose::translation({0, 0, -8}));
  s.w.commit();
  EXPECT_EQ(s.w.raycast({0, 0, 0}, {0, 0, -1}, 20)->model, a);
  ASSERT_TRUE(s.w.set_pose(a, Pose::translation({3, 0, -5})));
  EXPECT_EQ(s.w.raycast({0, 0, 0}, {0, 0, -1}, 20)->model, a);  // stale until the commit
  s.w.commit();
  EXPECT_EQ(s.w.raycast({0, 0, 0}, {0, 0, -1}, 20)->model, b);
  EXPECT_EQ(s.w.raycast({3, 0, 0}, {0, 0, -1}, 20)->model, a);
  ASSERT_TRUE(s.w.remove_model(b));
  s.w.commit();
  EXPECT_FALSE(s.w.raycast({0, 0, 0}, {0, 0, -1}, 20));
  // The freed slot comes back with a new generation; the old id names nothing.
  const ModelId c = s.add("c", s.sphere, ModelKind::Dynamic, Pose::translation({0, 0, -4}));
  s.w.commit();
  const auto hit = s.w.raycast({0, 0, 0}, {0, 0, -1}, 20);
  ASSERT_TRUE(hit);
  EXPECT_EQ(hit->model, c);
  EXPECT_NE(hit->model, b);
  ASSERT_TRUE(s.w.remove_model(a));
  s.w.commit();
  EXPECT_FALSE(s.w.raycast({3, 0, 0}, {0, 0, -1}, 20));
  EXPECT_FALSE(s.w.closest_point({3, 0, -5}, 0.5f));
}

TEST(WorldQueries, ConcurrentQueriesAgree) {
  Scene s(15);
  std::mt19937 rng(151);
  const auto rays = random_rays(rng, 2000);
  const std::vector<ModelId> ignore{s.movable[3]};
  auto run = [&](std::vector<float>& out) {
    for (const auto& [o, d] : rays) {
      const auto h = s.w.raycast(o, d, 40.0f, {ignore});
      const auto c = s.w.closest_point(o, 2.0f);
      out.push_back(h ? h->distance : -1.0f);
      out.push_back(c ? c->distance : -1.0f);
      out.push_back(s.w.line_of_sight(o, o + d * 5.0f) ? 1.0f : 0.0f);
    }
  };
  std::vector<float> serial, t1, t2;
  run(serial);
  std::thread a([&] { run(t1); }), b([&] { run(t2); });
  a.join();
  b.join();
  EXPECT_EQ(serial, t1);
  EXPECT_EQ(serial, t2);
}

}  // namespace

// Structural changes are committed by the first query after them: no stale Embree scene is
// ever traced, and the caller need not remember World::commit().
TEST(WorldQueries, QueriesAfterAddAndRemoveNeedNoExplicitCommit) {
  vw::World w;
  const auto box = *w.add_mesh("box", *vw::primitives::box({0.5f, 0.5f, 0.5f}));
  vw::ModelDef d;
  d.name = "wall";
  d.mesh = box;
  d.kind = vw::ModelKind::Stationary;
  d.pose = vw::Pose::translation({0, 0, -5});
  const auto wall = *w.add_model(d);
  auto hit = w.raycast({0, 0, 0}, {0, 0, -1}, 100);
  ASSERT_TRUE(hit.has_value());
  EXPECT_EQ(hit->model, wall);
  EXPECT_NEAR(hit->distance, 4.5f, 1e-5);
  d.name = "crate";
  d.kind = vw::ModelKind::Dynamic;
  d.pose = vw::Pose::translation({0, 0, -2});
  const auto crate = *w.add_model(d);
  hit = w.raycast({0, 0, 0}, {0, 0, -1}, 100);
  ASSERT_TRUE(hit.has_value());
  EXPECT_EQ(hit->model, crate);
  ASSERT_TRUE(w.remove_model(crate).has_value());
  hit = w.raycast({0, 0, 0}, {0, 0, -1}, 100);
  ASSERT_TRUE(hit.has_value());
  EXPECT_EQ(hit->model, wall);
}
