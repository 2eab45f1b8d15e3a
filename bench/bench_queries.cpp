// World queries side by side with the raw libraries, on one scene: a room of stationary walls,
// floor, ceiling and pillars, plus ~1000 movable boxes and spheres at random poses.
//   (1) World::raycast, (2) raw rtcIntersect1 on an equivalent hand-built Embree scene (same
//   blas per mesh, same static scene, same instances, same flags), (3) Bullet's
//   btCollisionWorld::rayTest (btBvhTriangleMeshShape room, btBoxShape / btSphereShape movables,
//   btDbvtBroadphase). The same 100k precomputed rays for all three.
// Also: visibility from one eye (ours, batched) vs raw rtcOccluded1 / rtcOccluded1M /
// rtcOccluded16; the top-level commit against the number of moving instances; inside() vs the
// winding number; overlap().
//   ./build/queries/bench/vw_bench --benchmark_filter='Query|Commit|Visib|Inside|Overlap'
#include <embree3/rtcore.h>

#include <array>
#include <cmath>
#include <map>
#include <memory>
#include <random>
#include <string>
#include <vector>

#include <benchmark/benchmark.h>
#include <btBulletCollisionCommon.h>

#include "vw/geometry/mesh_check.hpp"
#include "vw/geometry/primitives.hpp"
#include "vw/world/world.hpp"

namespace {

using vw::Pose;
using vw::Vec3;

constexpr float kRayLength = 50.0f;
constexpr std::size_t kRays = 100000;

// Appended, not "m" + to_string(i): GCC 12's -Wrestrict misfires on the latter at -O3.
std::string name(char prefix, std::size_t i) {
  std::string n(1, prefix);
  n.append(std::to_string(i));
  return n;
}

Vec3 uniform_in(std::mt19937& rng, Vec3 lo, Vec3 hi) {
  std::uniform_real_distribution<float> u(0.0f, 1.0f);
  return lo + Vec3(u(rng), u(rng), u(rng)) * (hi - lo);
}

vw::Quat random_quat(std::mt19937& rng) {
  std::uniform_real_distribution<float> u(0.0f, 1.0f);
  const float u1 = u(rng), u2 = u(rng) * 2 * vw::kPi, u3 = u(rng) * 2 * vw::kPi;
  const float s1 = std::sqrt(1 - u1), s2 = std::sqrt(u1);
  return {s2 * std::cos(u3), s1 * std::sin(u2), s1 * std::cos(u2), s2 * std::sin(u3)};
}

Vec3 random_unit(std::mt19937& rng) {
  std::normal_distribution<float> n(0.0f, 1.0f);
  Vec3 d(n(rng), n(rng), n(rng));
  while (glm::length(d) < 1e-3f) d = Vec3(n(rng), n(rng), n(rng));
  return glm::normalize(d);
}

// What every contender is built from: meshes, and models (mesh index, pose, box or sphere).
struct Movable {
  int mesh;  // 0 box, 1 sphere
  Vec3 half;
  float radius;
  Pose pose;
};
struct Stationary {
  vw::Mesh mesh;
  Pose pose;
};
struct SceneDesc {
  vw::Mesh box = *vw::primitives::box({1, 1, 1});  // scaled per model: one mesh per size below
  std::vector<vw::Mesh> meshes;                    // movable meshes
  std::vector<Movable> movables;
  std::vector<Stationary> stationary;
};

// A 40 x 10 x 40 m room; movables use 4 box sizes and 2 sphere sizes (shared meshes).
SceneDesc make_scene(std::size_t movables, std::uint32_t seed) {
  SceneDesc s;
  std::mt19937 rng(seed);
  const std::array<Vec3, 4> boxes = {Vec3(0.2f), Vec3(0.4f, 0.2f, 0.3f), Vec3(0.5f, 0.1f, 0.5f),
                                     Vec3(0.15f, 0.6f, 0.15f)};
  const std::array<float, 2> spheres = {0.25f, 0.4f};
  for (const Vec3& h : boxes) s.meshes.push_back(*vw::primitives::box(h));
  for (float r : spheres) s.meshes.push_back(*vw::primitives::ico_sphere(r, 2));
  s.stationary.push_back({*vw::primitives::plane(20, 20, 8), Pose::identity()});
  s.stationary.push_back({*vw::primitives::plane(20, 20, 8),
                          {vw::from_unit_axis_angle({1, 0, 0}, vw::kPi), {0, 10, 0}}});
  for (int k = 0; k < 4; ++k) {
    const float a = static_cast<float>(k) * vw::kPi / 2;
    const Vec3 c = vw::rotate(vw::from_unit_axis_angle({0, 1, 0}, a), Vec3(0, 5, -20.25f));
    s.stationary.push_back(
        {*vw::primitives::box({20.5f, 5, 0.25f}), {vw::from_unit_axis_angle({0, 1, 0}, a), c}});
  }
  for (int k = 0; k < 16; ++k) {
    const Vec3 c(-15.0f + 10.0f * static_cast<float>(k % 4), 5,
                 -15.0f + 10.0f * static_cast<float>(k / 4));
    s.stationary.push_back({*vw::primitives::cylinder(0.4f, 5, 24), Pose::translation(c)});
  }
  for (std::size_t i = 0; i < movables; ++i) {
    Movable m;
    const int kind = static_cast<int>(i % 6);
    m.mesh = kind;
    m.half = kind < 4 ? boxes[static_cast<std::size_t>(kind)] : Vec3(0.0f);
    m.radius = kind >= 4 ? spheres[static_cast<std::size_t>(kind - 4)] : 0.0f;
    m.pose = {random_quat(rng), uniform_in(rng, {-19, 0.5f, -19}, {19, 9.5f, 19})};
    s.movables.push_back(m);
  }
  return s;
}

struct Ray {
  Vec3 org, dir;
};

std::vector<Ray> make_rays(std::size_t n, std::uint32_t seed) {
  std::mt19937 rng(seed);
  std::vector<Ray> rays(n);
  for (Ray& r : rays) r = {uniform_in(rng, {-19, 0.2f, -19}, {19, 9.8f, 19}), random_unit(rng)};
  return rays;
}

// (1) Ours.
struct OursScene {
  vw::World world;
  explicit OursScene(const SceneDesc& s) {
    std::vector<vw::MeshId> ids;
    for (std::size_t i = 0; i < s.meshes.size(); ++i) {
      ids.push_back(*world.add_mesh(name('m', i), s.meshes[i]));
    }
    for (std::size_t i = 0; i < s.stationary.size(); ++i) {
      const vw::MeshId m = *world.add_mesh(name('s', i), s.stationary[i].mesh);
      vw::ModelDef d;
      d.name = name('s', i);
      d.mesh = m;
      d.kind = vw::ModelKind::Stationary;
      d.pose = s.stationary[i].pose;
      (void)*world.add_model(d);
    }
    for (std::size_t i = 0; i < s.movables.size(); ++i) {
      vw::ModelDef d;
      d.name = name('d', i);
      d.mesh = ids[static_cast<std::size_t>(s.movables[i].mesh)];
      d.kind = vw::ModelKind::Kinematic;
      d.pose = s.movables[i].pose;
      (void)*world.add_model(d);
    }
    world.commit();
  }
};

// (2) Raw Embree, built the way world_embree.cpp builds (blas HIGH, static HIGH, top MEDIUM).
RTCGeometry raw_triangles(RTCDevice dev, const vw::Mesh& mesh, const Pose& xf) {
  RTCGeometry g = rtcNewGeometry(dev, RTC_GEOMETRY_TYPE_TRIANGLE);
  auto* v = static_cast<float*>(rtcSetNewGeometryBuffer(
      g, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3, 3 * sizeof(float), mesh.vertices.size()));
  auto* t = static_cast<unsigned*>(rtcSetNewGeometryBuffer(
      g, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3, 3 * sizeof(unsigned), mesh.triangles.size()));
  for (std::size_t i = 0; i < mesh.vertices.size(); ++i) {
    const Vec3 w = xf.apply(mesh.vertices[i]);
    v[3 * i] = w.x;
    v[3 * i + 1] = w.y;
    v[3 * i + 2] = w.z;
  }
  for (std::size_t i = 0; i < mesh.triangles.size(); ++i) {
    for (int k = 0; k < 3; ++k) t[3 * i + k] = mesh.triangles[i][k];
  }
  rtcCommitGeometry(g);
  return g;
}

void set_matrix(RTCGeometry g, const Pose& p) {
  const vw::Mat4 m = p.matrix();  // column-major 4x4, as Embree's FLOAT4X4_COLUMN_MAJOR
  rtcSetGeometryTransform(g, 0, RTC_FORMAT_FLOAT4X4_COLUMN_MAJOR, &m[0][0]);
}

struct RawScene {
  RTCDevice dev = nullptr;
  std::vector<RTCScene> blas;
  RTCScene stat = nullptr, top = nullptr;
  std::vector<RTCGeometry> instances;  // movable instances, in order

  RawScene(const SceneDesc& s, RTCBuildQuality top_quality = RTC_BUILD_QUALITY_MEDIUM,
           bool top_dynamic = false) {
    dev = rtcNewDevice("threads=1");
    for (const vw::Mesh& m : s.meshes) {
      RTCScene b = rtcNewScene(dev);
      rtcSetSceneFlags(b, RTC_SCENE_FLAG_ROBUST);
      rtcSetSceneBuildQuality(b, RTC_BUILD_QUALITY_HIGH);
      RTCGeometry g = raw_triangles(dev, m, Pose::identity());
      rtcAttachGeometry(b, g);
      rtcReleaseGeometry(g);
      rtcCommitScene(b);
      blas.push_back(b);
    }
    stat = rtcNewScene(dev);
    rtcSetSceneFlags(stat, RTC_SCENE_FLAG_ROBUST);
    rtcSetSceneBuildQuality(stat, RTC_BUILD_QUALITY_HIGH);
    for (const Stationary& st : s.stationary) {
      RTCGeometry g = raw_triangles(dev, st.mesh, st.pose);
      rtcAttachGeometry(stat, g);
      rtcReleaseGeometry(g);
    }
    rtcCommitScene(stat);
    top = rtcNewScene(dev);
    rtcSetSceneFlags(
        top, top_dynamic ? RTC_SCENE_FLAG_DYNAMIC | RTC_SCENE_FLAG_ROBUST : RTC_SCENE_FLAG_ROBUST);
    rtcSetSceneBuildQuality(top, top_quality);
    RTCGeometry si = rtcNewGeometry(dev, RTC_GEOMETRY_TYPE_INSTANCE);
    rtcSetGeometryInstancedScene(si, stat);
    set_matrix(si, Pose::identity());
    rtcCommitGeometry(si);
    rtcAttachGeometry(top, si);
    rtcReleaseGeometry(si);
    for (const Movable& m : s.movables) {
      RTCGeometry g = rtcNewGeometry(dev, RTC_GEOMETRY_TYPE_INSTANCE);
      rtcSetGeometryInstancedScene(g, blas[static_cast<std::size_t>(m.mesh)]);
      set_matrix(g, m.pose);
      rtcCommitGeometry(g);
      rtcAttachGeometry(top, g);
      rtcReleaseGeometry(g);  // the scene keeps it alive
      instances.push_back(g);
    }
    rtcCommitScene(top);
  }
  ~RawScene() {
    rtcReleaseScene(top);
    rtcReleaseScene(stat);
    for (RTCScene b : blas) rtcReleaseScene(b);
    rtcReleaseDevice(dev);
  }
  RawScene(const RawScene&) = delete;
  RawScene& operator=(const RawScene&) = delete;
};

RTCRay raw_ray(const Vec3& o, const Vec3& d, float tnear, float tfar) {
  RTCRay r;
  r.org_x = o.x;
  r.org_y = o.y;
  r.org_z = o.z;
  r.tnear = tnear;
  r.dir_x = d.x;
  r.dir_y = d.y;
  r.dir_z = d.z;
  r.time = 0;
  r.tfar = tfar;
  r.mask = 0xffffffffu;
  r.id = 0;
  r.flags = 0;
  return r;
}

// (3) Bullet.
struct BulletScene {
  btDefaultCollisionConfiguration config;
  btCollisionDispatcher dispatcher{&config};
  btDbvtBroadphase broadphase;
  btCollisionWorld world{&dispatcher, &broadphase, &config};
  btTriangleMesh room_triangles;
  std::unique_ptr<btBvhTriangleMeshShape> room_shape;
  std::vector<std::unique_ptr<btCollisionShape>> shapes;
  std::vector<std::unique_ptr<btCollisionObject>> objects;

  static btTransform transform(const Pose& p) {
    return btTransform(btQuaternion(p.q.b, p.q.c, p.q.d, p.q.a), btVector3(p.p.x, p.p.y, p.p.z));
  }

  explicit BulletScene(const SceneDesc& s) {
    for (const Stationary& st : s.stationary) {
      for (const auto& t : st.mesh.triangles) {
        btVector3 v[3];
        for (int k = 0; k < 3; ++k) {
          const Vec3 w = st.pose.apply(st.mesh.vertices[t[k]]);
          v[k] = btVector3(w.x, w.y, w.z);
        }
        room_triangles.addTriangle(v[0], v[1], v[2]);
      }
    }
    room_shape = std::make_unique<btBvhTriangleMeshShape>(&room_triangles, true);
    add(room_shape.get(), Pose::identity());
    for (const Movable& m : s.movables) {
      if (m.radius > 0) {
        shapes.push_back(std::make_unique<btSphereShape>(m.radius));
      } else {
        auto box = std::make_unique<btBoxShape>(btVector3(m.half.x, m.half.y, m.half.z));
        box->setMargin(0);
        shapes.push_back(std::move(box));
      }
      add(shapes.back().get(), m.pose);
    }
    world.updateAabbs();
  }
  void add(btCollisionShape* shape, const Pose& p) {
    objects.push_back(std::make_unique<btCollisionObject>());
    objects.back()->setCollisionShape(shape);
    objects.back()->setWorldTransform(transform(p));
    world.addCollisionObject(objects.back().get());
  }
};

struct Fixture {
  SceneDesc desc = make_scene(1000, 7);
  std::vector<Ray> rays = make_rays(kRays, 8);
  OursScene ours{desc};
  RawScene raw{desc, RTC_BUILD_QUALITY_MEDIUM, true};  // as World builds its top level
  std::unique_ptr<BulletScene> bullet;
};

Fixture& fixture() {
  static Fixture f;
  return f;
}

std::string top_label(std::int64_t quality, std::int64_t dynamic) {
  std::string l = quality == RTC_BUILD_QUALITY_LOW ? "top LOW" : "top MEDIUM";
  if (dynamic) l.append(" DYNAMIC");
  return l;
}

void rays_processed(benchmark::State& state, std::size_t per_iteration) {
  state.SetItemsProcessed(static_cast<std::int64_t>(state.iterations()) *
                          static_cast<std::int64_t>(per_iteration));
}

void BM_QueryRaycast_World(benchmark::State& state) {
  Fixture& f = fixture();
  std::size_t hits = 0;
  for (auto _ : state) {
    for (const Ray& r : f.rays) {
      const auto h = f.ours.world.raycast(r.org, r.dir, kRayLength);
      hits += h.has_value();
      benchmark::DoNotOptimize(h);
    }
  }
  state.counters["hit%"] =
      100.0 * static_cast<double>(hits) / static_cast<double>(state.iterations() * f.rays.size());
  rays_processed(state, f.rays.size());
}
BENCHMARK(BM_QueryRaycast_World)->Unit(benchmark::kMillisecond);

void raw_raycast(benchmark::State& state, RTCScene top) {
  Fixture& f = fixture();
  std::size_t hits = 0;
  for (auto _ : state) {
    for (const Ray& r : f.rays) {
      RTCIntersectContext ctx;
      rtcInitIntersectContext(&ctx);
      RTCRayHit rh;
      rh.ray = raw_ray(r.org, r.dir, 0.0f, kRayLength);
      rh.hit.geomID = RTC_INVALID_GEOMETRY_ID;
      rh.hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
      rtcIntersect1(top, &ctx, &rh);
      hits += rh.hit.geomID != RTC_INVALID_GEOMETRY_ID;
      benchmark::DoNotOptimize(rh);
    }
  }
  state.counters["hit%"] =
      100.0 * static_cast<double>(hits) / static_cast<double>(state.iterations() * f.rays.size());
  rays_processed(state, f.rays.size());
}

void BM_QueryRaycast_RawEmbree(benchmark::State& state) {
  raw_raycast(state, fixture().raw.top);
}
BENCHMARK(BM_QueryRaycast_RawEmbree)->Unit(benchmark::kMillisecond);

// The same rays with the top level built at other qualities and flags: what each costs in
// tracing (the commit side is BM_Commit_RawEmbree). Args: build quality, DYNAMIC flag.
void BM_QueryRaycast_RawEmbreeTop(benchmark::State& state) {
  Fixture& f = fixture();
  static std::map<std::pair<std::int64_t, std::int64_t>, std::unique_ptr<RawScene>> scenes;
  auto& scene = scenes[{state.range(0), state.range(1)}];
  if (!scene) {
    scene = std::make_unique<RawScene>(f.desc, static_cast<RTCBuildQuality>(state.range(0)),
                                       state.range(1) != 0);
  }
  state.SetLabel(top_label(state.range(0), state.range(1)));
  raw_raycast(state, scene->top);
}
BENCHMARK(BM_QueryRaycast_RawEmbreeTop)
    ->ArgsProduct({{RTC_BUILD_QUALITY_LOW, RTC_BUILD_QUALITY_MEDIUM}, {0, 1}})
    ->Unit(benchmark::kMillisecond);

void BM_QueryRaycast_Bullet(benchmark::State& state) {
  Fixture& f = fixture();
  if (!f.bullet) f.bullet = std::make_unique<BulletScene>(f.desc);
  btCollisionWorld& world = f.bullet->world;
  std::size_t hits = 0;
  for (auto _ : state) {
    for (const Ray& r : f.rays) {
      const Vec3 to = r.org + r.dir * kRayLength;
      const btVector3 a(r.org.x, r.org.y, r.org.z), b(to.x, to.y, to.z);
      btCollisionWorld::ClosestRayResultCallback cb(a, b);
      world.rayTest(a, b, cb);
      hits += cb.hasHit();
      benchmark::DoNotOptimize(cb.m_closestHitFraction);
    }
  }
  state.counters["hit%"] =
      100.0 * static_cast<double>(hits) / static_cast<double>(state.iterations() * f.rays.size());
  rays_processed(state, f.rays.size());
}
BENCHMARK(BM_QueryRaycast_Bullet)->Unit(benchmark::kMillisecond);

// --- visibility: one eye (a head in the room), many targets (everyone's hands and heads) ---

struct Targets {
  Vec3 eye{0.3f, 1.7f, 0.2f};
  std::vector<Vec3> points;
  Targets() {
    std::mt19937 rng(9);
    for (int i = 0; i < 10000; ++i)
      points.push_back(uniform_in(rng, {-19, 0.2f, -19}, {19, 9.8f, 19}));
  }
};

const Targets& targets() {
  static Targets t;
  return t;
}

float margin(float d) {
  return std::min(d * 1e-4f, 1e-3f);
}

void BM_Visibility_World(benchmark::State& state) {
  Fixture& f = fixture();
  const Targets& t = targets();
  std::vector<std::uint8_t> out(t.points.size());
  for (auto _ : state) {
    f.ours.world.visibility(t.eye, t.points, out);
    benchmark::DoNotOptimize(out.data());
  }
  std::size_t visible = 0;
  for (auto v : out) visible += v;
  state.counters["visible%"] =
      100.0 * static_cast<double>(visible) / static_cast<double>(out.size());
  rays_processed(state, t.points.size());
}
BENCHMARK(BM_Visibility_World)->Unit(benchmark::kMicrosecond);

void BM_Visibility_WorldLineOfSightLoop(benchmark::State& state) {
  Fixture& f = fixture();
  const Targets& t = targets();
  for (auto _ : state) {
    for (const Vec3& p : t.points) benchmark::DoNotOptimize(f.ours.world.line_of_sight(t.eye, p));
  }
  rays_processed(state, t.points.size());
}
BENCHMARK(BM_Visibility_WorldLineOfSightLoop)->Unit(benchmark::kMicrosecond);

RTCRay segment_ray(const Vec3& eye, const Vec3& p) {
  const Vec3 d = p - eye;
  const float dist = glm::length(d);
  const float m = margin(dist);
  return raw_ray(eye, d / dist, m, dist - m);
}

void BM_Visibility_RawOccluded1(benchmark::State& state) {
  Fixture& f = fixture();
  const Targets& t = targets();
  for (auto _ : state) {
    for (const Vec3& p : t.points) {
      RTCIntersectContext ctx;
      rtcInitIntersectContext(&ctx);
      RTCRay r = segment_ray(t.eye, p);
      rtcOccluded1(f.raw.top, &ctx, &r);
      benchmark::DoNotOptimize(r.tfar);
    }
  }
  rays_processed(state, t.points.size());
}
BENCHMARK(BM_Visibility_RawOccluded1)->Unit(benchmark::kMicrosecond);

void BM_Visibility_RawOccluded1M(benchmark::State& state) {
  Fixture& f = fixture();
  const Targets& t = targets();
  const auto flags = static_cast<RTCIntersectContextFlags>(state.range(0));
  std::vector<RTCRay> rays(256);
  for (auto _ : state) {
    RTCIntersectContext ctx;
    rtcInitIntersectContext(&ctx);
    ctx.flags = flags;
    for (std::size_t base = 0; base < t.points.size(); base += rays.size()) {
      const std::size_t n = std::min(rays.size(), t.points.size() - base);
      for (std::size_t i = 0; i < n; ++i) rays[i] = segment_ray(t.eye, t.points[base + i]);
      rtcOccluded1M(f.raw.top, &ctx, rays.data(), static_cast<unsigned>(n), sizeof(RTCRay));
      benchmark::DoNotOptimize(rays.data());
    }
  }
  rays_processed(state, t.points.size());
}
BENCHMARK(BM_Visibility_RawOccluded1M)
    ->Arg(RTC_INTERSECT_CONTEXT_FLAG_INCOHERENT)
    ->Arg(RTC_INTERSECT_CONTEXT_FLAG_COHERENT)
    ->Unit(benchmark::kMicrosecond);

void BM_Visibility_RawOccluded16(benchmark::State& state) {
  Fixture& f = fixture();
  const Targets& t = targets();
  for (auto _ : state) {
    RTCIntersectContext ctx;
    rtcInitIntersectContext(&ctx);
    ctx.flags = static_cast<RTCIntersectContextFlags>(state.range(0));
    for (std::size_t base = 0; base < t.points.size(); base += 16) {
      alignas(64) RTCRay16 r;
      alignas(64) int valid[16];
      for (std::size_t i = 0; i < 16; ++i) {
        const bool on = base + i < t.points.size();
        valid[i] = on ? -1 : 0;
        const RTCRay one =
            on ? segment_ray(t.eye, t.points[base + i]) : raw_ray(t.eye, {0, 0, 1}, 0, 0);
        r.org_x[i] = one.org_x;
        r.org_y[i] = one.org_y;
        r.org_z[i] = one.org_z;
        r.dir_x[i] = one.dir_x;
        r.dir_y[i] = one.dir_y;
        r.dir_z[i] = one.dir_z;
        r.tnear[i] = one.tnear;
        r.tfar[i] = one.tfar;
        r.time[i] = 0;
        r.mask[i] = 0xffffffffu;
        r.id[i] = 0;
        r.flags[i] = 0;
      }
      rtcOccluded16(valid, f.raw.top, &ctx, &r);
      benchmark::DoNotOptimize(r.tfar);
    }
  }
  rays_processed(state, t.points.size());
}
// COHERENT packets left out: run after the INCOHERENT ones in the same process, rtcOccluded16
// never returned (Embree 3.13.5); alone they ran at ~1.2M rays/s, 2.5x slower than incoherent.
BENCHMARK(BM_Visibility_RawOccluded16)
    ->Arg(RTC_INTERSECT_CONTEXT_FLAG_INCOHERENT)
    ->Unit(benchmark::kMicrosecond);

// --- the per-step commit: every movable instance moved each iteration ---

std::vector<Pose> jittered(const SceneDesc& s, std::uint64_t i) {
  std::vector<Pose> p;
  p.reserve(s.movables.size());
  const float dx = 0.001f * static_cast<float>(i % 7);
  for (const Movable& m : s.movables) p.push_back({m.pose.q, m.pose.p + Vec3(dx, 0, 0)});
  return p;
}

struct CommitFixture {
  SceneDesc desc;
  std::unique_ptr<OursScene> ours;
  std::vector<vw::ModelId> ids;
  std::array<std::vector<Pose>, 2> poses;
};

CommitFixture& commit_fixture(std::size_t n) {
  static std::array<std::unique_ptr<CommitFixture>, 3> cache;
  const std::size_t k = n <= 100 ? 0 : n <= 1000 ? 1 : 2;
  if (!cache[k]) {
    cache[k] = std::make_unique<CommitFixture>();
    cache[k]->desc = make_scene(n, 21);
    cache[k]->poses = {jittered(cache[k]->desc, 0), jittered(cache[k]->desc, 1)};
  }
  return *cache[k];
}

void BM_Commit_WorldSetPoseAndCommit(benchmark::State& state) {
  CommitFixture& f = commit_fixture(static_cast<std::size_t>(state.range(0)));
  if (!f.ours) {
    f.ours = std::make_unique<OursScene>(f.desc);
    f.ids.clear();
    for (vw::ModelId id : f.ours->world.models()) {
      if (f.ours->world.info(id)->kind != vw::ModelKind::Stationary) f.ids.push_back(id);
    }
  }
  std::uint64_t it = 0;
  for (auto _ : state) {
    const auto& poses = f.poses[it++ % 2];
    for (std::size_t i = 0; i < f.ids.size(); ++i) (void)f.ours->world.set_pose(f.ids[i], poses[i]);
    f.ours->world.commit();
  }
  state.counters["instances"] = static_cast<double>(f.ids.size());
  state.SetItemsProcessed(static_cast<std::int64_t>(state.iterations() * f.ids.size()));
}
BENCHMARK(BM_Commit_WorldSetPoseAndCommit)
    ->Arg(100)
    ->Arg(1000)
    ->Arg(10000)
    ->Unit(benchmark::kMicrosecond);

// set_pose alone, to subtract from the above: what the commit itself costs.
void BM_Commit_WorldSetPoseOnly(benchmark::State& state) {
  CommitFixture& f = commit_fixture(static_cast<std::size_t>(state.range(0)));
  if (!f.ours) {
    state.SkipWithError("run BM_Commit_WorldSetPoseAndCommit first");
    return;
  }
  std::uint64_t it = 0;
  for (auto _ : state) {
    const auto& poses = f.poses[it++ % 2];
    for (std::size_t i = 0; i < f.ids.size(); ++i) (void)f.ours->world.set_pose(f.ids[i], poses[i]);
  }
  f.ours->world.commit();
  state.SetItemsProcessed(static_cast<std::int64_t>(state.iterations() * f.ids.size()));
}
BENCHMARK(BM_Commit_WorldSetPoseOnly)
    ->Arg(100)
    ->Arg(1000)
    ->Arg(10000)
    ->Unit(benchmark::kMicrosecond);

// Raw: set every instance's matrix, commit each geometry, commit the top level.
// Args: instances, build quality, DYNAMIC flag.
void BM_Commit_RawEmbree(benchmark::State& state) {
  CommitFixture& f = commit_fixture(static_cast<std::size_t>(state.range(0)));
  RawScene raw(f.desc, static_cast<RTCBuildQuality>(state.range(1)), state.range(2) != 0);
  std::uint64_t it = 0;
  for (auto _ : state) {
    const auto& poses = f.poses[it++ % 2];
    for (std::size_t i = 0; i < raw.instances.size(); ++i) {
      set_matrix(raw.instances[i], poses[i]);
      rtcCommitGeometry(raw.instances[i]);
    }
    rtcCommitScene(raw.top);
  }
  state.SetLabel(top_label(state.range(1), state.range(2)));
  state.SetItemsProcessed(static_cast<std::int64_t>(state.iterations() * raw.instances.size()));
}
BENCHMARK(BM_Commit_RawEmbree)
    ->ArgsProduct({{100, 1000, 10000}, {RTC_BUILD_QUALITY_LOW, RTC_BUILD_QUALITY_MEDIUM}, {0, 1}})
    ->Unit(benchmark::kMicrosecond);

// --- inside(): Embree parity along 3 rays vs the winding number over every triangle ---

struct InsideFixture {
  vw::World world;
  std::vector<vw::ModelId> ids;  // a box and a 1280-triangle sphere
  std::vector<vw::Mesh> meshes;
  std::vector<Vec3> points;
  InsideFixture() {
    meshes = {*vw::primitives::box({0.5f, 0.5f, 0.5f}), *vw::primitives::ico_sphere(0.5f, 3)};
    for (std::size_t i = 0; i < meshes.size(); ++i) {
      vw::ModelDef d;
      d.name = name('m', i);
      d.mesh = *world.add_mesh(d.name, meshes[i]);
      d.kind = vw::ModelKind::Kinematic;
      ids.push_back(*world.add_model(d));
    }
    world.commit();
    std::mt19937 rng(5);
    for (int i = 0; i < 1000; ++i) points.push_back(uniform_in(rng, Vec3(-0.8f), Vec3(0.8f)));
  }
};

InsideFixture& inside_fixture() {
  static InsideFixture f;
  return f;
}

void BM_Inside_World(benchmark::State& state) {
  InsideFixture& f = inside_fixture();
  const vw::ModelId id = f.ids[static_cast<std::size_t>(state.range(0))];
  for (auto _ : state) {
    for (const Vec3& p : f.points) benchmark::DoNotOptimize(f.world.inside(id, p));
  }
  state.SetLabel(state.range(0) == 0 ? "box, 12 tris" : "sphere, 1280 tris");
  state.SetItemsProcessed(static_cast<std::int64_t>(state.iterations() * f.points.size()));
}
BENCHMARK(BM_Inside_World)->Arg(0)->Arg(1)->Unit(benchmark::kMicrosecond);

void BM_Inside_WindingNumber(benchmark::State& state) {
  InsideFixture& f = inside_fixture();
  const vw::Mesh& m = f.meshes[static_cast<std::size_t>(state.range(0))];
  for (auto _ : state) {
    for (const Vec3& p : f.points) benchmark::DoNotOptimize(vw::point_inside(m, p));
  }
  state.SetLabel(state.range(0) == 0 ? "box, 12 tris" : "sphere, 1280 tris");
  state.SetItemsProcessed(static_cast<std::int64_t>(state.iterations() * f.points.size()));
}
BENCHMARK(BM_Inside_WindingNumber)->Arg(0)->Arg(1)->Unit(benchmark::kMicrosecond);

// --- overlap(): two posed models, touching or not ---

void BM_Overlap_World(benchmark::State& state) {
  InsideFixture& f = inside_fixture();
  const vw::ModelId a = f.ids[0], b = f.ids[1];
  // Apart (boxes of both overlap, the surfaces miss by ~0.07 at the box's edge) / deep.
  const Vec3 at = state.range(0) == 0 ? Vec3(0.9f, 0.9f, 0) : Vec3(0.5f, 0.1f, 0);
  (void)f.world.set_pose(b, {vw::from_unit_axis_angle({0, 1, 0}, 0.3f), at});
  f.world.commit();
  bool result = false;
  for (auto _ : state) {
    result = *f.world.overlap(a, b);
    benchmark::DoNotOptimize(result);
  }
  (void)f.world.set_pose(b, Pose::identity());
  f.world.commit();
  state.SetLabel(result ? "box vs sphere(1280), overlapping" : "box vs sphere(1280), apart");
}
BENCHMARK(BM_Overlap_World)->Arg(0)->Arg(1)->Unit(benchmark::kMicrosecond);

}  // namespace
