// Embree side of the world: one device, a blas per mesh, a static scene of stationary models in
// world coordinates, and a top-level scene of instances (the static scene once, identity, plus
// one per movable model). All queries run on `top` and are const: every bit of per-query state
// lives in a context on the caller's stack, so queries may run from several threads at once.

#include <embree3/rtcore.h>

#include <algorithm>
#include <array>
#include <atomic>
#include <cassert>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <limits>
#include <string>
#include <vector>

#include "contact_cache.hpp"
#include "vw/geometry/mesh_check.hpp"
#include "world_impl.hpp"

namespace vw {

namespace {

constexpr float kInf = std::numeric_limits<float>::infinity();

// A pose as Embree's quaternion decomposition: no scale, skew or shift; rotation (a, b, c, d) =
// (r, i, j, k); translation p. The one place that converts; tested through rays against
// Pose::apply.
RTCQuaternionDecomposition to_rtc(const Pose& pose) {
  RTCQuaternionDecomposition qd;
  rtcInitQuaternionDecomposition(&qd);
  rtcQuaternionDecompositionSetQuaternion(&qd, pose.q.a, pose.q.b, pose.q.c, pose.q.d);
  rtcQuaternionDecompositionSetTranslation(&qd, pose.p.x, pose.p.y, pose.p.z);
  return qd;
}

void record_error(void* user, RTCError code, const char* message) {
  auto* impl = static_cast<World::Impl*>(user);
  impl->embree_error = "Embree error " + std::to_string(static_cast<int>(code)) + ": " +
                       (message ? message : "(no message)");
}

// A triangle geometry with its own copies of the vertices (Embree pads them for SIMD loads);
// primID == triangle index. `xf` maps mesh coordinates to the geometry's frame.
RTCGeometry new_triangle_geometry(RTCDevice device, const Mesh& mesh, const Pose& xf) {
  RTCGeometry g = rtcNewGeometry(device, RTC_GEOMETRY_TYPE_TRIANGLE);
  auto* v = static_cast<float*>(rtcSetNewGeometryBuffer(
      g, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3, 3 * sizeof(float), mesh.vertices.size()));
  auto* t = static_cast<unsigned*>(rtcSetNewGeometryBuffer(
      g, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3, 3 * sizeof(unsigned), mesh.triangles.size()));
  if (v) {
    for (std::size_t i = 0; i < mesh.vertices.size(); ++i) {
      const Vec3 w = xf.apply(mesh.vertices[i]);
      v[3 * i + 0] = w.x;
      v[3 * i + 1] = w.y;
      v[3 * i + 2] = w.z;
    }
  }
  if (t) {
    for (std::size_t i = 0; i < mesh.triangles.size(); ++i) {
      for (int k = 0; k < 3; ++k) t[3 * i + k] = mesh.triangles[i][k];
    }
  }
  rtcCommitGeometry(g);
  return g;
}

void set_slot(std::vector<std::uint32_t>& map, unsigned geom, std::uint32_t slot) {
  if (map.size() <= geom) map.resize(geom + 1, kNone);
  map[geom] = slot;
}

// The slot a hit belongs to: instance id in `top`, then geometry id inside the static scene.
std::uint32_t hit_slot(const World::Impl& w, unsigned inst, unsigned geom) {
  if (inst == w.static_instance) {
    return geom < w.static_geom_to_slot.size() ? w.static_geom_to_slot[geom] : kNone;
  }
  return inst < w.top_geom_to_slot.size() ? w.top_geom_to_slot[inst] : kNone;
}

bool ignored(const World::Impl& w, std::span<const ModelId> ignore, std::uint32_t slot) {
  if (ignore.empty()) return false;
  const ModelId id = w.id_of(slot);
  return std::find(ignore.begin(), ignore.end(), id) != ignore.end();
}

// Extended intersection context: Embree hands &rtc back to the filter, which recovers the rest.
struct QueryContext {
  RTCIntersectContext rtc;  // must stay the first member
  const World::Impl* world;
  std::span<const ModelId> ignore;
};

void ignore_filter(const RTCFilterFunctionNArguments* args) {
  const auto* qc = reinterpret_cast<const QueryContext*>(args->context);
  for (unsigned i = 0; i < args->N; ++i) {
    if (args->valid[i] != -1) continue;
    const unsigned inst = RTCHitN_instID(args->hit, args->N, i, 0);
    const unsigned geom = RTCHitN_geomID(args->hit, args->N, i);
    const std::uint32_t slot = hit_slot(*qc->world, inst, geom);
    if (slot == kNone || ignored(*qc->world, qc->ignore, slot)) args->valid[i] = 0;
  }
}

void init_context(QueryContext& qc, const World::Impl& w, const QueryFilter& filter) {
  rtcInitIntersectContext(&qc.rtc);  // flags: INCOHERENT
  qc.world = &w;
  qc.ignore = filter.ignore;
  if (!filter.ignore.empty()) qc.rtc.filter = ignore_filter;
}

bool finite(const Vec3& v) {
  return std::isfinite(v.x) && std::isfinite(v.y) && std::isfinite(v.z);
}

RTCRay make_ray(const Vec3& org, const Vec3& dir, float tnear, float tfar) {
  RTCRay r;
  r.org_x = org.x;
  r.org_y = org.y;
  r.org_z = org.z;
  r.tnear = tnear;
  r.dir_x = dir.x;
  r.dir_y = dir.y;
  r.dir_z = dir.z;
  r.time = 0;
  r.tfar = tfar;
  r.mask = 0xffffffffu;
  r.id = 0;
  r.flags = 0;
  return r;
}

// Occlusion rays skip this much of either end of the segment (relative, capped at 1 mm), so a
// target lying on a surface, or an eye on one, is not hidden by that surface itself.
float segment_margin(float distance) {
  return std::min(distance * 1e-4f, 1e-3f);
}

// Ericson, Real-Time Collision Detection 5.1.5: closest point on triangle abc to p.
Vec3 closest_on_triangle(const Vec3& p, const Vec3& a, const Vec3& b, const Vec3& c) {
  const Vec3 ab = b - a, ac = c - a, ap = p - a;
  const float d1 = glm::dot(ab, ap), d2 = glm::dot(ac, ap);
  if (d1 <= 0 && d2 <= 0) return a;
  const Vec3 bp = p - b;
  const float d3 = glm::dot(ab, bp), d4 = glm::dot(ac, bp);
  if (d3 >= 0 && d4 <= d3) return b;
  const float vc = d1 * d4 - d3 * d2;
  if (vc <= 0 && d1 >= 0 && d3 <= 0) return a + (d1 / (d1 - d3)) * ab;
  const Vec3 cp = p - c;
  const float d5 = glm::dot(ab, cp), d6 = glm::dot(ac, cp);
  if (d6 >= 0 && d5 <= d6) return c;
  const float vb = d5 * d2 - d1 * d6;
  if (vb <= 0 && d2 >= 0 && d6 <= 0) return a + (d2 / (d2 - d6)) * ac;
  const float va = d3 * d6 - d5 * d4;
  if (va <= 0 && (d4 - d3) >= 0 && (d5 - d6) >= 0) {
    return b + ((d4 - d3) / ((d4 - d3) + (d5 - d6))) * (c - b);
  }
  const float denom = 1.0f / (va + vb + vc);
  return a + ab * (vb * denom) + ac * (vc * denom);
}

struct ClosestQuery {
  const World::Impl* world;
  std::span<const ModelId> ignore;
  bool stationary_only = false;
  float best = kInf;
  std::uint32_t slot = kNone, triangle = 0;
  Vec3 point{0.0f};  // world frame
};

// Called by rtcPointQuery for every triangle whose leaf touches the query sphere. The query in
// args is in world space; our instances are rigid, so the distance is computed in the model's
// frame (the point brought in by the pose) and is the world distance. Ties: lower (slot, tri).
bool closest_callback(RTCPointQueryFunctionArguments* args) {
  auto* cq = static_cast<ClosestQuery*>(args->userPtr);
  const World::Impl& w = *cq->world;
  if (args->context->instStackSize == 0) return false;  // top holds only instances
  const std::uint32_t slot = hit_slot(w, args->context->instID[0], args->geomID);
  if (slot == kNone || ignored(w, cq->ignore, slot)) return false;
  if (cq->stationary_only && args->context->instID[0] != w.static_instance) return false;
  const Pose& pose = w.states[slot].pose;
  const Mesh& mesh = w.meshes[w.slots[slot].mesh.slot()].mesh;
  const Triangle& t = mesh.triangles[args->primID];
  const Vec3 q = pose.to_local(Vec3(args->query->x, args->query->y, args->query->z));
  const Vec3 c =
      closest_on_triangle(q, mesh.vertices[t[0]], mesh.vertices[t[1]], mesh.vertices[t[2]]);
  const float d = glm::length(c - q);
  if (d > cq->best) return false;
  if (d == cq->best && (slot > cq->slot || (slot == cq->slot && args->primID >= cq->triangle))) {
    return false;
  }
  cq->best = d;
  cq->slot = slot;
  cq->triangle = args->primID;
  cq->point = pose.apply(c);
  // Shrink the search, a hair above d so an exact tie in another leaf is still visited.
  const float r = d * (1.0f + 1e-6f) + 1e-12f;
  if (r < args->query->radius) {
    args->query->radius = r;
    return true;
  }
  return false;
}

// inside(): every crossing of a ray with the model's own blas, rejected so traversal goes on.
struct CrossingContext {
  RTCIntersectContext rtc;  // must stay the first member
  std::array<std::pair<unsigned, float>, 64> hits;
  std::size_t count = 0;
  std::vector<std::pair<unsigned, float>> more;
};

void crossing_filter(const RTCFilterFunctionNArguments* args) {
  auto* cc = reinterpret_cast<CrossingContext*>(args->context);
  for (unsigned i = 0; i < args->N; ++i) {
    if (args->valid[i] != -1) continue;
    const std::pair<unsigned, float> h{RTCHitN_primID(args->hit, args->N, i),
                                       RTCRayN_tfar(args->ray, args->N, i)};
    if (cc->count < cc->hits.size()) {
      cc->hits[cc->count++] = h;
    } else {
      cc->more.push_back(h);
    }
    args->valid[i] = 0;
  }
}

// Parity of crossings along one direction: 1 inside, 0 outside, -1 when the ray met an edge or
// a vertex (two triangles at the same distance), where the count means nothing.
int parity_along(RTCScene blas, const Vec3& p, const Vec3& dir) {
  CrossingContext cc;
  rtcInitIntersectContext(&cc.rtc);
  cc.rtc.filter = crossing_filter;
  RTCRayHit rh;
  rh.ray = make_ray(p, dir, 0.0f, kInf);
  rh.hit.geomID = RTC_INVALID_GEOMETRY_ID;
  rh.hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
  rtcIntersect1(blas, &cc.rtc, &rh);
  std::vector<std::pair<unsigned, float>> all(cc.hits.begin(),
                                              cc.hits.begin() + static_cast<long>(cc.count));
  all.insert(all.end(), cc.more.begin(), cc.more.end());
  // Spatial splits may report one triangle from several leaves: count each triangle once.
  std::sort(all.begin(), all.end());
  all.erase(std::unique(all.begin(), all.end(),
                        [](const auto& x, const auto& y) { return x.first == y.first; }),
            all.end());
  std::sort(all.begin(), all.end(),
            [](const auto& x, const auto& y) { return x.second < y.second; });
  for (std::size_t i = 1; i < all.size(); ++i) {
    const float scale = std::max(1.0f, std::fabs(all[i].second));
    if (all[i].second - all[i - 1].second <= 1e-5f * scale) return -1;
  }
  if (!all.empty() && all.front().second <= 1e-6f) return -1;  // on the surface
  return static_cast<int>(all.size() % 2);
}

// overlap(): one Embree user geometry per model, one primitive per candidate triangle.
struct CollideMesh {
  const Mesh* mesh = nullptr;
  std::vector<Vec3> world;          // vertices in world coordinates
  std::vector<std::uint32_t> tris;  // primID -> triangle index
};

void collide_bounds(const RTCBoundsFunctionArguments* args) {
  const auto* cm = static_cast<const CollideMesh*>(args->geometryUserPtr);
  const Triangle& t = cm->mesh->triangles[cm->tris[args->primID]];
  const Vec3 a = cm->world[t[0]], b = cm->world[t[1]], c = cm->world[t[2]];
  const Vec3 lo = glm::min(a, glm::min(b, c)), hi = glm::max(a, glm::max(b, c));
  args->bounds_o->lower_x = lo.x;
  args->bounds_o->lower_y = lo.y;
  args->bounds_o->lower_z = lo.z;
  args->bounds_o->upper_x = hi.x;
  args->bounds_o->upper_y = hi.y;
  args->bounds_o->upper_z = hi.z;
}

struct CollideJob {
  const CollideMesh* a;
  const CollideMesh* b;
  std::atomic<bool> found{false};
};

bool degenerate(const Vec3& a, const Vec3& b, const Vec3& c) {
  const glm::dvec3 n = glm::cross(glm::dvec3(b - a), glm::dvec3(c - a));
  return glm::dot(n, n) == 0.0;
}

// Called concurrently from Embree's threads: reads shared data only, writes one atomic.
void collide_callback(void* user, RTCCollision* collisions, unsigned int count) {
  auto* job = static_cast<CollideJob*>(user);
  for (unsigned i = 0; i < count; ++i) {
    if (job->found.load(std::memory_order_relaxed)) return;
    const Triangle& ta = job->a->mesh->triangles[job->a->tris[collisions[i].primID0]];
    const Triangle& tb = job->b->mesh->triangles[job->b->tris[collisions[i].primID1]];
    const Vec3 &a0 = job->a->world[ta[0]], &a1 = job->a->world[ta[1]], &a2 = job->a->world[ta[2]];
    const Vec3 &b0 = job->b->world[tb[0]], &b1 = job->b->world[tb[1]], &b2 = job->b->world[tb[2]];
    if (degenerate(a0, a1, a2) || degenerate(b0, b1, b2)) continue;
    if (triangles_intersect(a0, a1, a2, b0, b1, b2)) {
      job->found.store(true, std::memory_order_relaxed);
      return;
    }
  }
}

RTCScene collide_scene(RTCDevice device, CollideMesh& cm) {
  RTCScene s = rtcNewScene(device);
  RTCGeometry g = rtcNewGeometry(device, RTC_GEOMETRY_TYPE_USER);
  rtcSetGeometryUserPrimitiveCount(g, static_cast<unsigned>(cm.tris.size()));
  rtcSetGeometryUserData(g, &cm);
  rtcSetGeometryBoundsFunction(g, collide_bounds, nullptr);
  rtcCommitGeometry(g);
  rtcAttachGeometry(s, g);
  rtcReleaseGeometry(g);
  rtcCommitScene(s);
  return s;
}

std::string describe(ModelId id) {
  return "model " + std::to_string(id.index) + ":" + std::to_string(id.generation);
}

}  // namespace

// --- scenes ---------------------------------------------------------------------------------

void World::Impl::embree_init() {
  const std::string config = "threads=" + std::to_string(std::max(1, def.threads));
  device = rtcNewDevice(config.c_str());
  if (!device) {
    std::fprintf(stderr, "vw::World: cannot create the Embree device (%s), error %d\n",
                 config.c_str(), static_cast<int>(rtcGetDeviceError(nullptr)));
    std::abort();
  }
  rtcSetDeviceErrorFunction(device, record_error, this);

  static_scene = rtcNewScene(device);
  rtcSetSceneFlags(static_scene, RTC_SCENE_FLAG_ROBUST | RTC_SCENE_FLAG_CONTEXT_FILTER_FUNCTION);
  rtcSetSceneBuildQuality(static_scene, RTC_BUILD_QUALITY_HIGH);
  rtcCommitScene(static_scene);

  // Instances move every step, so the top level is rebuilt at each commit. MEDIUM, not LOW:
  // measured (BM_Commit_RawEmbree) LOW rebuilds ~2x slower for 100-10k instances (it builds a
  // two-level structure), and traces no faster (BM_QueryRaycast_RawEmbreeTop).
  top = rtcNewScene(device);
  rtcSetSceneFlags(
      top, RTC_SCENE_FLAG_DYNAMIC | RTC_SCENE_FLAG_ROBUST | RTC_SCENE_FLAG_CONTEXT_FILTER_FUNCTION);
  rtcSetSceneBuildQuality(top, RTC_BUILD_QUALITY_MEDIUM);
  RTCGeometry inst = rtcNewGeometry(device, RTC_GEOMETRY_TYPE_INSTANCE);
  rtcSetGeometryInstancedScene(inst, static_scene);
  const RTCQuaternionDecomposition identity = to_rtc(Pose::identity());
  rtcSetGeometryTransformQuaternion(inst, 0, &identity);
  rtcCommitGeometry(inst);
  static_instance = rtcAttachGeometry(top, inst);
  rtcReleaseGeometry(inst);
  set_slot(top_geom_to_slot, static_instance, kNone);
  rtcCommitScene(top);
  static_dirty = false;
  top_dirty = false;
}

void World::Impl::embree_release() {
  for (MeshData& m : meshes) {
    if (m.blas) rtcReleaseScene(m.blas);
    m.blas = nullptr;
  }
  if (top) rtcReleaseScene(top);
  if (static_scene) rtcReleaseScene(static_scene);
  if (device) rtcReleaseDevice(device);
  top = static_scene = nullptr;
  device = nullptr;
  top_geom_to_slot.clear();
  static_geom_to_slot.clear();
  static_instance = kNone;
}

Result<void> World::Impl::embree_build_mesh(MeshData& m) {
  embree_error.clear();
  m.blas = rtcNewScene(device);
  rtcSetSceneFlags(m.blas, RTC_SCENE_FLAG_ROBUST | RTC_SCENE_FLAG_CONTEXT_FILTER_FUNCTION);
  rtcSetSceneBuildQuality(m.blas, RTC_BUILD_QUALITY_HIGH);
  if (!m.mesh.triangles.empty()) {
    RTCGeometry g = new_triangle_geometry(device, m.mesh, Pose::identity());
    rtcAttachGeometry(m.blas, g);
    rtcReleaseGeometry(g);
  }
  rtcCommitScene(m.blas);
  if (rtcGetDeviceError(device) != RTC_ERROR_NONE || !embree_error.empty()) {
    rtcReleaseScene(m.blas);
    m.blas = nullptr;
    return fail("mesh '" + m.name + "': Embree could not build its scene (" +
                (embree_error.empty() ? std::string("unknown error") : embree_error) + ")");
  }
  return {};
}

void World::Impl::embree_add_model(std::uint32_t slot) {
  Slot& s = slots[slot];
  const MeshData& m = meshes[s.mesh.slot()];
  const Pose& pose = states[slot].pose;
  s.rtc_geom = kNone;
  if (s.kind == ModelKind::Stationary) {
    if (m.mesh.triangles.empty()) return;
    RTCGeometry g = new_triangle_geometry(device, m.mesh, pose);
    s.rtc_geom = rtcAttachGeometry(static_scene, g);
    rtcReleaseGeometry(g);
    set_slot(static_geom_to_slot, s.rtc_geom, slot);
    static_dirty = true;
    contacts->statics.clear();  // bodies near it may touch it now
  } else {
    RTCGeometry g = rtcNewGeometry(device, RTC_GEOMETRY_TYPE_INSTANCE);
    rtcSetGeometryInstancedScene(g, m.blas);
    const RTCQuaternionDecomposition qd = to_rtc(pose);
    rtcSetGeometryTransformQuaternion(g, 0, &qd);
    rtcCommitGeometry(g);
    s.rtc_geom = rtcAttachGeometry(top, g);
    rtcReleaseGeometry(g);
    set_slot(top_geom_to_slot, s.rtc_geom, slot);
  }
  s.moved_since_commit = false;
  top_dirty = true;
}

void World::Impl::embree_remove_model(std::uint32_t slot) {
  Slot& s = slots[slot];
  if (s.rtc_geom == kNone) return;
  if (s.kind == ModelKind::Stationary) {
    rtcDetachGeometry(static_scene, s.rtc_geom);
    static_geom_to_slot[s.rtc_geom] = kNone;
    static_dirty = true;
  } else {
    rtcDetachGeometry(top, s.rtc_geom);
    top_geom_to_slot[s.rtc_geom] = kNone;
  }
  s.rtc_geom = kNone;
  top_dirty = true;
}

void World::Impl::embree_commit() {
  bool changed = top_dirty;
  for (std::uint32_t i = 0; i < slots.size(); ++i) {
    Slot& s = slots[i];
    if (!s.alive || !s.moved_since_commit) continue;
    s.moved_since_commit = false;
    if (s.rtc_geom == kNone) continue;
    // Stationary coordinates are fixed forever (the world refuses to move them; restore() flags
    // every slot): nothing to redo.
    if (s.kind == ModelKind::Stationary) continue;
    RTCGeometry g = rtcGetGeometry(top, s.rtc_geom);
    const RTCQuaternionDecomposition qd = to_rtc(states[i].pose);
    rtcSetGeometryTransformQuaternion(g, 0, &qd);
    rtcCommitGeometry(g);
    changed = true;
  }
  if (static_dirty) {
    rtcCommitScene(static_scene);
    rtcCommitGeometry(rtcGetGeometry(top, static_instance));  // its bounds follow the scene
    static_dirty = false;
    changed = true;
  }
  if (changed) rtcCommitScene(top);
  top_dirty = false;
}

// --- queries --------------------------------------------------------------------------------

void World::commit() {
  impl_->embree_commit();
}

// Queries on `top` need it committed since the last add or remove (Embree's rule: a scene with
// attached or detached geometry must be committed before it is traced). Rather than leave that
// to the caller, the first query after a structural change commits, once, under a lock; poses
// changed since the last commit are merely stale until the next step. Queries that find the
// scenes clean take no lock.
void World::Impl::ensure_committed() const {
  if (!top_dirty.load(std::memory_order_acquire) && !static_dirty.load(std::memory_order_acquire)) {
    return;
  }
  std::lock_guard<std::mutex> lock(commit_mutex);
  if (top_dirty.load() || static_dirty.load()) const_cast<Impl*>(this)->embree_commit();
}
#define VW_ENSURE_COMMITTED(w) (w).ensure_committed()

std::optional<RayHit> World::raycast(const Vec3& origin, const Vec3& direction, float max_distance,
                                     const QueryFilter& filter) const {
  const Impl& w = *impl_;
  VW_ENSURE_COMMITTED(w);
  const float len = glm::length(direction);
  if (!(len > 0) || !finite(origin) || !finite(direction) || !(max_distance > 0)) {
    return std::nullopt;
  }
  const Vec3 dir = direction / len;
  QueryContext qc;
  init_context(qc, w, filter);
  RTCRayHit rh;
  rh.ray = make_ray(origin, dir, 0.0f, max_distance);
  rh.hit.geomID = RTC_INVALID_GEOMETRY_ID;
  rh.hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
  if (filter.stationary_only) {
    // The stationary models alone: their own scene, traced directly (as visibility() does).
    if (w.static_scene == nullptr) return std::nullopt;
    RTCIntersectContext plain;
    rtcInitIntersectContext(&plain);
    rtcIntersect1(w.static_scene, &plain, &rh);
    rh.hit.instID[0] = w.static_instance;  // as a hit through the top scene's instance reads
  } else {
    rtcIntersect1(w.top, &qc.rtc, &rh);
  }
  if (rh.hit.geomID == RTC_INVALID_GEOMETRY_ID) return std::nullopt;
  const std::uint32_t slot = hit_slot(w, rh.hit.instID[0], rh.hit.geomID);
  if (slot == kNone) return std::nullopt;

  RayHit hit;
  hit.model = w.id_of(slot);
  hit.triangle = rh.hit.primID;
  hit.distance = rh.ray.tfar;
  hit.point = origin + dir * rh.ray.tfar;
  // Embree's Ng is cross(v1 - v0, v2 - v0) of the triangle as stored: the front (CCW) side, in
  // world coordinates for the static scene (stored posed) and in the model's frame for
  // instances, so those get the pose's rotation. Never flipped toward the ray: a hit from behind
  // has dot(normal, direction) > 0.
  const Vec3 ng(rh.hit.Ng_x, rh.hit.Ng_y, rh.hit.Ng_z);
  const float nl = glm::length(ng);
  const Vec3 n = nl > 0 ? ng / nl : Vec3(0.0f);
  hit.normal = rh.hit.instID[0] == w.static_instance ? n : w.states[slot].pose.apply_direction(n);
  return hit;
}

bool World::line_of_sight(const Vec3& from, const Vec3& to, const QueryFilter& filter) const {
  const Impl& w = *impl_;
  VW_ENSURE_COMMITTED(w);
  const Vec3 d = to - from;
  const float dist = glm::length(d);
  if (!finite(from) || !finite(to)) return false;
  if (!(dist > 0)) return true;
  const float margin = segment_margin(dist);
  QueryContext qc;
  init_context(qc, w, filter);
  RTCRay ray = make_ray(from, d / dist, margin, dist - margin);
  if (filter.stationary_only) {
    if (w.static_scene == nullptr) return true;
    RTCIntersectContext plain;
    rtcInitIntersectContext(&plain);
    rtcOccluded1(w.static_scene, &plain, &ray);
  } else {
    rtcOccluded1(w.top, &qc.rtc, &ray);
  }
  return ray.tfar >= 0;  // Embree sets tfar to -inf when occluded
}

void World::visibility(const Vec3& eye, std::span<const Vec3> targets, std::span<std::uint8_t> out,
                       const QueryFilter& filter) const {
  const Impl& w = *impl_;
  VW_ENSURE_COMMITTED(w);
  assert(out.size() >= targets.size());
  const std::size_t n = std::min(targets.size(), out.size());
  QueryContext qc;
  init_context(qc, w, filter);
  // The stream API in chunks on the stack, flagged incoherent: measured in bench_queries.cpp
  // (BM_Visibility_*) ~25% faster than a loop of rtcOccluded1 and ~1.8x faster than packets of
  // 16; the COHERENT flag makes streams and packets ~4x slower on scattered targets.
  constexpr std::size_t kChunk = 256;
  std::array<RTCRay, kChunk> rays;
  std::array<std::uint8_t, kChunk> traced;
  for (std::size_t base = 0; base < n; base += kChunk) {
    const std::size_t m = std::min(kChunk, n - base);
    for (std::size_t i = 0; i < m; ++i) {
      const Vec3 d = targets[base + i] - eye;
      const float dist = glm::length(d);
      traced[i] = dist > 0 && finite(targets[base + i]) && finite(eye);
      if (traced[i]) {
        const float margin = segment_margin(dist);
        rays[i] = make_ray(eye, d / dist, margin, dist - margin);
      } else {
        rays[i] = make_ray(eye, Vec3(0, 0, 1), kInf, -kInf);  // inactive: tnear > tfar
      }
    }
    if (filter.stationary_only) {
      if (w.static_scene != nullptr) {
        RTCIntersectContext plain;
        rtcInitIntersectContext(&plain);
        rtcOccluded1M(w.static_scene, &plain, reinterpret_cast<RTCRay*>(rays.data()),
                      static_cast<unsigned>(m), sizeof(RTCRay));
      }
    } else {
      rtcOccluded1M(w.top, &qc.rtc, reinterpret_cast<RTCRay*>(rays.data()),
                    static_cast<unsigned>(m), sizeof(RTCRay));
    }
    for (std::size_t i = 0; i < m; ++i) {
      const Vec3& t = targets[base + i];
      if (traced[i]) {
        out[base + i] = rays[i].tfar >= 0 ? 1 : 0;
      } else {
        out[base + i] = finite(t) && finite(eye) ? 1 : 0;  // the target is the eye
      }
    }
  }
}

std::optional<ClosestPoint> World::closest_point(const Vec3& p, float radius,
                                                 const QueryFilter& filter) const {
  const Impl& w = *impl_;
  VW_ENSURE_COMMITTED(w);
  if (!finite(p) || !(radius >= 0)) return std::nullopt;
  ClosestQuery cq;
  cq.world = &w;
  cq.ignore = filter.stationary_only ? std::span<const ModelId>() : filter.ignore;
  cq.stationary_only = filter.stationary_only;
  cq.best = radius;
  RTCPointQuery q;
  q.x = p.x;
  q.y = p.y;
  q.z = p.z;
  q.time = 0;
  q.radius = radius;
  RTCPointQueryContext pc;
  rtcInitPointQueryContext(&pc);
  rtcPointQuery(w.top, &q, &pc, closest_callback, &cq);
  if (cq.slot == kNone) return std::nullopt;
  return ClosestPoint{w.id_of(cq.slot), cq.triangle, cq.point, cq.best};
}

Result<bool> World::inside(ModelId id, const Vec3& p) const {
  const Impl& w = *impl_;
  const std::uint32_t slot = w.slot_of(id);
  if (slot == kNone) return fail("inside(): " + describe(id) + " is not a live model");
  const Slot& s = w.slots[slot];
  const MeshData& m = w.meshes[s.mesh.slot()];
  if (!m.coherent) {
    return fail("inside(): model '" + s.name + "' (mesh '" + m.name +
                "') is not coherent, so it has no inside: " + m.incoherent_reason);
  }
  if (!finite(p)) return fail("inside(): the point is not finite");
  const Vec3 local = w.states[slot].pose.to_local(p);
  // Three fixed directions, none along an axis or a diagonal; the majority of the directions
  // that did not graze an edge decides.
  static const std::array<Vec3, 3> kDirs = {glm::normalize(Vec3(0.5773f, 0.6313f, 0.5180f)),
                                            glm::normalize(Vec3(-0.7071f, 0.1234f, 0.6963f)),
                                            glm::normalize(Vec3(0.2113f, -0.9211f, -0.3272f))};
  int votes_in = 0, votes_out = 0;
  for (const Vec3& d : kDirs) {
    const int r = parity_along(m.blas, local, d);
    if (r == 1) ++votes_in;
    if (r == 0) ++votes_out;
    if (votes_in >= 2) return true;
    if (votes_out >= 2) return false;
  }
  if (votes_in != votes_out) return votes_in > votes_out;
  // Rays grazed edges or disagreed: the winding number settles it (nullopt: on the surface).
  return point_inside(m.mesh, local).value_or(false);
}

Result<bool> World::overlap(ModelId a, ModelId b) const {
  const Impl& w = *impl_;
  const std::uint32_t sa = w.slot_of(a), sb = w.slot_of(b);
  if (sa == kNone) return fail("overlap(): " + describe(a) + " is not a live model");
  if (sb == kNone) return fail("overlap(): " + describe(b) + " is not a live model");
  if (sa == sb) return fail("overlap(): a model cannot be tested against itself");

  std::array<CollideMesh, 2> cm;
  std::array<Vec3, 2> lo, hi;
  const std::array<std::uint32_t, 2> slot{sa, sb};
  for (int k = 0; k < 2; ++k) {
    const Mesh& mesh = w.meshes[w.slots[slot[k]].mesh.slot()].mesh;
    const Pose& pose = w.states[slot[k]].pose;
    cm[k].mesh = &mesh;
    cm[k].world.resize(mesh.vertices.size());
    lo[k] = Vec3(kInf);
    hi[k] = Vec3(-kInf);
    for (std::size_t i = 0; i < mesh.vertices.size(); ++i)
      cm[k].world[i] = pose.apply(mesh.vertices[i]);
    for (const Triangle& t : mesh.triangles) {
      for (std::uint32_t v : t) {
        lo[k] = glm::min(lo[k], cm[k].world[v]);
        hi[k] = glm::max(hi[k], cm[k].world[v]);
      }
    }
  }
  // Whole-model boxes apart: nothing can touch.
  const Vec3 blo = glm::max(lo[0], lo[1]), bhi = glm::min(hi[0], hi[1]);
  if (blo.x > bhi.x || blo.y > bhi.y || blo.z > bhi.z) return false;

  // Only triangles reaching into the shared box can touch the other model.
  for (int k = 0; k < 2; ++k) {
    const Mesh& mesh = *cm[k].mesh;
    for (std::uint32_t f = 0; f < mesh.triangles.size(); ++f) {
      const Triangle& t = mesh.triangles[f];
      const Vec3 tl = glm::min(cm[k].world[t[0]], glm::min(cm[k].world[t[1]], cm[k].world[t[2]]));
      const Vec3 th = glm::max(cm[k].world[t[0]], glm::max(cm[k].world[t[1]], cm[k].world[t[2]]));
      if (tl.x <= bhi.x && tl.y <= bhi.y && tl.z <= bhi.z && th.x >= blo.x && th.y >= blo.y &&
          th.z >= blo.z) {
        cm[k].tris.push_back(f);
      }
    }
  }
  if (!cm[0].tris.empty() && !cm[1].tris.empty()) {
    RTCScene s0 = collide_scene(w.device, cm[0]);
    RTCScene s1 = collide_scene(w.device, cm[1]);
    CollideJob job;
    job.a = &cm[0];
    job.b = &cm[1];
    rtcCollide(s0, s1, collide_callback, &job);
    rtcReleaseScene(s0);
    rtcReleaseScene(s1);
    if (job.found.load()) return true;
  }

  // No surfaces cross: overlapping only if one model lies wholly inside the other.
  for (int k = 0; k < 2; ++k) {
    const std::uint32_t other = slot[1 - k];
    const Mesh& mesh = *cm[k].mesh;
    if (mesh.triangles.empty() || !w.meshes[w.slots[other].mesh.slot()].coherent) continue;
    const auto in = inside(w.id_of(other), cm[k].world[mesh.triangles[0][0]]);
    if (in && *in) return true;
  }
  return false;
}

}  // namespace vw
