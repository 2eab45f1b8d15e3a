// The world's storage and the step's table of contents. Embree lives in world_embree.cpp, the
// contact solver in dynamics.cpp.
#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>

#include <glm/geometric.hpp>
#include <glm/matrix.hpp>

#include "contact_cache.hpp"
#include "vw/geometry/mass.hpp"
#include "world_impl.hpp"

namespace vw {

const char* to_string(ModelKind k) {
  switch (k) {
    case ModelKind::Stationary:
      return "stationary";
    case ModelKind::Dynamic:
      return "dynamic";
    case ModelKind::Kinematic:
      return "kinematic";
  }
  return "?";
}

World::Impl::Impl(const WorldDef& d) : def(d), contacts(std::make_unique<ContactCache>()) {
  embree_init();
  dynamics_init();
}

World::Impl::~Impl() {
  for (MeshData& m : meshes) {
    if (m.blas) rtcReleaseScene(m.blas);
    m.blas = nullptr;
  }
  embree_release();
}

std::uint32_t World::Impl::slot_of(ModelId id) const {
  if (id.is_null() || id.slot() >= slots.size()) return kNone;
  const Slot& s = slots[id.slot()];
  return s.alive && s.generation == id.generation ? id.slot() : kNone;
}

namespace {

bool finite(const Vec3& v) {
  return std::isfinite(v.x) && std::isfinite(v.y) && std::isfinite(v.z);
}
bool finite(const Quat& q) {
  return std::isfinite(q.a) && std::isfinite(q.b) && std::isfinite(q.c) && std::isfinite(q.d);
}

std::string incoherence(const MeshReport& r) {
  std::string out;
  auto add = [&](const std::string& s) { out += (out.empty() ? "" : ", ") + s; };
  if (r.triangles == 0) add("it has no triangles");
  if (!r.closed) add("not closed (" + std::to_string(r.boundary_edges) + " boundary edges)");
  if (r.nonmanifold_edges) add(std::to_string(r.nonmanifold_edges) + " non-manifold edges");
  if (!r.oriented) add("not consistently oriented");
  if (r.self_intersections) {
    add(std::to_string(r.self_intersections) + " self-intersecting triangle pairs");
  }
  return out.empty() ? "not coherent" : out;
}

// Outward planes of a convex mesh, coplanar triangles merged; empty when the mesh is not convex.
std::vector<Vec4> convex_planes(const Mesh& m, float size) {
  std::vector<Vec4> planes;
  const float tol = 1e-4f * size;
  if (m.triangles.size() > 4096) return planes;  // convexity costs T * V: not for big meshes
  for (const Triangle& t : m.triangles) {
    const Vec3 a = m.vertices[t[0]], b = m.vertices[t[1]], c = m.vertices[t[2]];
    Vec3 n = glm::cross(b - a, c - a);
    const float len = glm::length(n);
    if (len < 1e-12f) continue;
    n /= len;
    const float w = -glm::dot(n, a);
    bool seen = false;
    for (const Vec4& p : planes) {
      if (glm::dot(Vec3(p), n) > 0.9999f && std::fabs(p.w - w) < tol) seen = true;
    }
    if (seen) continue;
    for (const Vec3& v : m.vertices) {
      if (glm::dot(n, v) + w > tol) return {};
    }
    planes.emplace_back(n, w);
  }
  return planes;
}

// The true edges of a convex hull (a diagonal of a face lies on one plane only), each with its
// direction's index in `dirs` (parallel edges share one).
void convex_edges(const Mesh& m, const std::vector<Vec4>& planes,
                  std::vector<std::array<std::uint32_t, 3>>& out, std::vector<Vec3>& dirs) {
  std::vector<std::pair<std::uint32_t, std::uint32_t>> edges;
  for (const Triangle& t : m.triangles) {
    for (int k = 0; k < 3; ++k) {
      std::uint32_t a = t[k], b = t[(k + 1) % 3];
      if (a > b) std::swap(a, b);
      edges.emplace_back(a, b);
    }
  }
  std::sort(edges.begin(), edges.end());
  edges.erase(std::unique(edges.begin(), edges.end()), edges.end());
  for (auto [a, b] : edges) {
    const Vec3 mid = 0.5f * (m.vertices[a] + m.vertices[b]);
    int on = 0;
    for (const Vec4& p : planes) {
      if (std::fabs(glm::dot(Vec3(p), mid) + p.w) < 1e-4f) ++on;
    }
    const Vec3 d = m.vertices[b] - m.vertices[a];
    if (on < 2 || glm::length(d) < 1e-9f) continue;
    const Vec3 u = glm::normalize(d);
    std::uint32_t k = 0;
    while (k < dirs.size() && std::fabs(glm::dot(dirs[k], u)) < 0.9999f) ++k;
    if (k == dirs.size()) dirs.push_back(u);
    out.push_back({a, b, k});
  }
}

// Contact points of a convex shape: its vertices and the midpoints of its edges, so that an edge
// resting across a face still finds support.
std::vector<Vec3> convex_points(const Mesh& m,
                                const std::vector<std::array<std::uint32_t, 3>>& edges) {
  std::vector<Vec3> pts = m.vertices;
  if (m.vertices.size() > 64) return pts;
  for (const auto& e : edges) pts.push_back(0.5f * (m.vertices[e[0]] + m.vertices[e[1]]));
  return pts;
}

}  // namespace

World::World(const WorldDef& def) : impl_(std::make_unique<Impl>(def)) {}
World::~World() = default;

const WorldDef& World::def() const {
  return impl_->def;
}

Result<MeshId> World::add_mesh(std::string name, Mesh mesh, ShapeKind shape) {
  Impl& w = *impl_;
  auto report = check_mesh(mesh);
  if (!report) return fail("mesh '" + name + "': " + report.error().message);
  if (mesh.triangles.empty()) return fail("mesh '" + name + "': has no triangles");
  MeshData m;
  m.name = std::move(name);
  m.report = *report;
  m.coherent = report->coherent;
  if (!m.coherent) m.incoherent_reason = incoherence(*report);

  m.aabb_min = m.aabb_max = mesh.vertices[mesh.triangles[0][0]];
  for (const Triangle& t : mesh.triangles) {
    for (std::uint32_t i : t) {
      m.aabb_min = glm::min(m.aabb_min, mesh.vertices[i]);
      m.aabb_max = glm::max(m.aabb_max, mesh.vertices[i]);
    }
  }
  const float size = std::max(glm::length(m.aabb_max - m.aabb_min), 1e-6f);

  if (m.coherent) {
    auto mp = mass_properties(mesh, 1.0f);
    if (!mp) return fail("mesh '" + m.name + "': " + mp.error().message);
    m.volume = mp->volume;
    m.com = mp->center_of_mass;
    m.inertia_unit = mp->inertia;
  } else {
    m.com = 0.5f * (m.aabb_min + m.aabb_max);
  }
  float rmin = 1e30f, rmax = 0;
  for (const Vec3& v : mesh.vertices) {
    const float r = glm::length(v - m.com);
    rmin = std::min(rmin, r);
    rmax = std::max(rmax, r);
  }
  m.radius = rmax;

  m.planes = m.coherent ? convex_planes(mesh, size) : std::vector<Vec4>{};
  const bool convex = !m.planes.empty();
  const bool round = convex && rmax - rmin <= 0.01f * rmax && mesh.vertices.size() >= 12;
  switch (shape) {
    case ShapeKind::Auto:
      m.shape = round ? ShapeKind::Sphere : convex ? ShapeKind::Convex : ShapeKind::Mesh;
      break;
    case ShapeKind::Sphere:
      if (!m.coherent) return fail("mesh '" + m.name + "': a sphere shape needs a coherent mesh");
      m.shape = ShapeKind::Sphere;
      break;
    case ShapeKind::Convex:
      if (!convex) return fail("mesh '" + m.name + "': not convex, cannot use a convex shape");
      m.shape = ShapeKind::Convex;
      break;
    case ShapeKind::Mesh:
      m.shape = ShapeKind::Mesh;
      break;
  }
  if (m.shape == ShapeKind::Sphere) {
    // The tessellation's vertices lie on the sphere: the mean of their distances is its radius.
    double sum = 0;
    for (const Vec3& v : mesh.vertices) sum += glm::length(v - m.com);
    m.radius = static_cast<float>(sum / static_cast<double>(mesh.vertices.size()));
  }
  if (m.shape == ShapeKind::Convex && mesh.vertices.size() <= 64) {  // edge axes cost E_a * E_b
    convex_edges(mesh, m.planes, m.edges, m.edge_dirs);
  }
  m.points = m.shape == ShapeKind::Convex ? convex_points(mesh, m.edges) : mesh.vertices;
  for (const Vec3& p : m.points) m.points_reach = std::max(m.points_reach, glm::length(p));
  if (m.shape == ShapeKind::Sphere) {
    m.min_width = 2 * m.radius;
  } else if (m.shape == ShapeKind::Convex) {
    m.min_width = std::numeric_limits<float>::max();
    for (const Vec4& p : m.planes) {
      float depth = 0;
      for (const Vec3& v : mesh.vertices) depth = std::max(depth, -(glm::dot(Vec3(p), v) + p.w));
      m.min_width = std::min(m.min_width, depth);
    }
  }
  m.mesh = std::move(mesh);

  if (auto ok = w.embree_build_mesh(m); !ok) {
    if (m.blas) rtcReleaseScene(m.blas);
    return fail("mesh '" + m.name + "': " + ok.error().message);
  }
  w.meshes.push_back(std::move(m));
  return MeshId{static_cast<std::uint32_t>(w.meshes.size())};
}

const Mesh* World::mesh(MeshId id) const {
  if (id.is_null() || id.slot() >= impl_->meshes.size()) return nullptr;
  return &impl_->meshes[id.slot()].mesh;
}

std::string_view World::mesh_name(MeshId id) const {
  if (id.is_null() || id.slot() >= impl_->meshes.size()) return {};
  return impl_->meshes[id.slot()].name;
}

bool World::mesh_coherent(MeshId id) const {
  return !id.is_null() && id.slot() < impl_->meshes.size() && impl_->meshes[id.slot()].coherent;
}

std::size_t World::mesh_count() const {
  return impl_->meshes.size();
}

namespace {

Result<void> check_material(const std::string& who, const Material& m) {
  if (!std::isfinite(m.restitution) || m.restitution < 0 || m.restitution > 1) {
    return fail(who + ": restitution must be in [0, 1]");
  }
  if (!std::isfinite(m.friction) || m.friction < 0) return fail(who + ": friction must be >= 0");
  if (!std::isfinite(m.rolling_resistance) || m.rolling_resistance < 0) {
    return fail(who + ": rolling_resistance must be >= 0");
  }
  if (!std::isfinite(m.mass) || m.mass < 0) return fail(who + ": mass must be >= 0");
  if (m.mass == 0 && (!std::isfinite(m.density) || !(m.density > 0))) {
    return fail(who + ": density must be > 0 (or give a mass)");
  }
  return {};
}

}  // namespace

Result<ModelId> World::add_model(const ModelDef& d) {
  Impl& w = *impl_;
  const std::string who = "model '" + d.name + "'";
  if (d.name.empty()) return fail("model: a name is required");
  if (find(d.name)) return fail(who + ": a model with this name already exists");
  if (d.mesh.is_null() || d.mesh.slot() >= w.meshes.size()) return fail(who + ": unknown mesh");
  const MeshData& m = w.meshes[d.mesh.slot()];
  auto q = normalize(d.pose.q);
  if (!q) return fail(who + ": pose: " + q.error().message);
  if (!finite(d.pose.p)) return fail(who + ": pose: position is not finite");
  if (!finite(d.linear_velocity) || !finite(d.angular_velocity)) {
    return fail(who + ": velocity is not finite");
  }
  if (auto ok = check_material(who, d.material); !ok) return std::unexpected(ok.error());
  if (d.kind == ModelKind::Dynamic && !m.coherent) {
    return fail(who + ": mesh '" + m.name + "' cannot be dynamic: " + m.incoherent_reason +
                "; only coherent meshes have mass properties");
  }

  std::uint32_t slot;
  if (!w.free_slots.empty()) {
    slot = w.free_slots.back();
    w.free_slots.pop_back();
  } else {
    slot = static_cast<std::uint32_t>(w.slots.size());
    w.slots.emplace_back();
    w.states.emplace_back();
  }
  Slot& s = w.slots[slot];
  const std::uint32_t generation = s.generation + 1;
  s = Slot{};
  s.generation = generation;
  s.alive = true;
  s.kind = d.kind;
  s.mesh = d.mesh;
  s.name = d.name;
  s.material = d.material;
  s.com_local = m.com;
  if (d.kind == ModelKind::Dynamic) {
    const double density = d.material.mass > 0 ? d.material.mass / m.volume : d.material.density;
    const double mass = density * m.volume;
    s.inv_mass = static_cast<float>(1.0 / mass);
    s.inv_inertia_local = glm::inverse(static_cast<float>(density) * m.inertia_unit);
  }
  BodyState& st = w.states[slot];
  st.pose = {*q, d.pose.p};
  if (d.kind == ModelKind::Stationary) {
    s.world_vertices.reserve(m.mesh.vertices.size());
    for (const Vec3& v : m.mesh.vertices) s.world_vertices.push_back(st.pose.apply(v));
  }
  st.v = d.kind == ModelKind::Stationary ? Vec3(0.0f) : d.linear_velocity;
  st.w = d.kind == ModelKind::Stationary ? Vec3(0.0f) : d.angular_velocity;
  w.embree_add_model(slot);
  return w.id_of(slot);
}

Result<void> World::remove_model(ModelId id) {
  Impl& w = *impl_;
  const std::uint32_t slot = w.slot_of(id);
  if (slot == kNone) return fail("remove_model: no such model (stale or null id)");
  Slot& s = w.slots[slot];
  if (s.holding != kNone) w.slots[s.holding].held_by = kNone;
  if (s.held_by != kNone) w.slots[s.held_by].holding = kNone;
  w.dynamics_forget(slot);
  w.embree_remove_model(slot);
  s.alive = false;
  s.rtc_geom = kNone;
  w.free_slots.push_back(slot);
  return {};
}

bool World::valid(ModelId id) const {
  return impl_->slot_of(id) != kNone;
}

std::optional<ModelInfo> World::info(ModelId id) const {
  const std::uint32_t slot = impl_->slot_of(id);
  if (slot == kNone) return std::nullopt;
  const Slot& s = impl_->slots[slot];
  const BodyState& st = impl_->states[slot];
  return ModelInfo{id,        s.name,     s.kind,
                   s.mesh,    s.material, st.pose,
                   st.v,      st.w,       s.inv_mass > 0 ? 1.0f / s.inv_mass : 0.0f,
                   s.sleeping};
}

std::optional<ModelId> World::find(std::string_view name) const {
  for (std::uint32_t i = 0; i < impl_->slots.size(); ++i) {
    if (impl_->slots[i].alive && impl_->slots[i].name == name) return impl_->id_of(i);
  }
  return std::nullopt;
}

std::vector<ModelId> World::models() const {
  std::vector<ModelId> out;
  for (std::uint32_t i = 0; i < impl_->slots.size(); ++i) {
    if (impl_->slots[i].alive) out.push_back(impl_->id_of(i));
  }
  return out;
}

std::size_t World::model_count() const {
  return impl_->slots.size() - impl_->free_slots.size();
}

// --- inputs ---

namespace {

Result<std::uint32_t> movable(const World::Impl& w, ModelId id, const char* what) {
  const std::uint32_t slot = w.slot_of(id);
  if (slot == kNone) return fail(std::string(what) + ": no such model (stale or null id)");
  if (w.slots[slot].kind == ModelKind::Stationary) {
    return fail(std::string(what) + ": model '" + w.slots[slot].name +
                "' is stationary; its coordinates are fixed forever");
  }
  return slot;
}

}  // namespace

void World::Impl::wake(std::uint32_t slot) {
  Slot& s = slots[slot];
  s.sleep_timer = 0;
  if (s.sleeping) {
    s.sleeping = false;
    woke.push_back(id_of(slot));
  }
}

Result<void> World::set_kinematic_target(ModelId id, const Pose& target) {
  auto slot = movable(*impl_, id, "set_kinematic_target");
  if (!slot) return std::unexpected(slot.error());
  Slot& s = impl_->slots[*slot];
  if (s.kind != ModelKind::Kinematic) {
    return fail("set_kinematic_target: model '" + s.name + "' is not kinematic");
  }
  auto q = normalize(target.q);
  if (!q || !finite(target.p)) return fail("set_kinematic_target: target pose is not finite");
  s.has_target = true;
  s.target = {*q, target.p};
  return {};
}

Result<void> World::set_pose(ModelId id, const Pose& pose) {
  auto slot = movable(*impl_, id, "set_pose");
  if (!slot) return std::unexpected(slot.error());
  auto q = normalize(pose.q);
  if (!q || !finite(pose.p)) return fail("set_pose: pose is not finite");
  impl_->states[*slot].pose = {*q, pose.p};
  impl_->slots[*slot].has_target = false;
  impl_->slots[*slot].moved_since_commit = true;
  impl_->wake(*slot);
  return {};
}

Result<void> World::set_velocity(ModelId id, const Vec3& linear, const Vec3& angular) {
  auto slot = movable(*impl_, id, "set_velocity");
  if (!slot) return std::unexpected(slot.error());
  if (!finite(linear) || !finite(angular)) return fail("set_velocity: velocity is not finite");
  impl_->states[*slot].v = linear;
  impl_->states[*slot].w = angular;
  impl_->slots[*slot].target_driven = false;
  impl_->wake(*slot);
  return {};
}

Result<void> World::set_body_state(ModelId id, const Pose& pose, const Vec3& linear,
                                   const Vec3& angular, bool sleeping) {
  auto slot = movable(*impl_, id, "set_body_state");
  if (!slot) return std::unexpected(slot.error());
  Impl& w = *impl_;
  Slot& s = w.slots[*slot];
  if (!finite(pose.q) || !finite(pose.p)) return fail("set_body_state: pose is not finite");
  if (std::fabs(pose.q.norm() - 1.0f) > 1e-4f) {
    return fail("set_body_state: rotation is not a unit quaternion");
  }
  if (!finite(linear) || !finite(angular)) return fail("set_body_state: velocity is not finite");
  if (sleeping && s.kind != ModelKind::Dynamic) {
    return fail("set_body_state: model '" + s.name +
                "' is kinematic; kinematic models do not sleep");
  }
  BodyState& st = w.states[*slot];
  st.pose = pose;
  s.has_target = false;
  s.target_driven = false;
  s.moved_since_commit = true;
  if (sleeping) {
    st.v = Vec3(0.0f);
    st.w = Vec3(0.0f);
    s.sleep_timer = w.def.sleep_time;
    if (!s.sleeping) {
      s.sleeping = true;
      w.slept.push_back(id);
    }
  } else {
    st.v = linear;
    st.w = angular;
    w.wake(*slot);
  }
  return {};
}

Result<void> World::apply_impulse(ModelId id, const Vec3& impulse, const Vec3& world_point) {
  auto slot = movable(*impl_, id, "apply_impulse");
  if (!slot) return std::unexpected(slot.error());
  const Slot& s = impl_->slots[*slot];
  if (s.kind != ModelKind::Dynamic)
    return fail("apply_impulse: model '" + s.name + "' is not dynamic");
  if (!finite(impulse) || !finite(world_point)) return fail("apply_impulse: not finite");
  BodyState& st = impl_->states[*slot];
  const Vec3 com = st.pose.apply(s.com_local);
  st.v += s.inv_mass * impulse;
  st.w += impl_->inv_inertia_world(*slot) * glm::cross(world_point - com, impulse);
  impl_->wake(*slot);
  return {};
}

Mat3 World::Impl::inv_inertia_world(std::uint32_t slot) const {
  const Mat3 r = to_matrix(states[slot].pose.q);
  return r * slots[slot].inv_inertia_local * glm::transpose(r);
}

Result<void> World::grab(ModelId hand, ModelId body) {
  Impl& w = *impl_;
  const std::uint32_t h = w.slot_of(hand), b = w.slot_of(body);
  if (h == kNone || b == kNone) return fail("grab: no such model (stale or null id)");
  if (w.slots[h].kind != ModelKind::Kinematic) return fail("grab: the hand must be kinematic");
  if (w.slots[b].kind != ModelKind::Dynamic) {
    return fail("grab: model '" + w.slots[b].name + "' is not dynamic");
  }
  if (w.slots[b].held_by != kNone && w.slots[b].held_by != h) {
    return fail("grab: model '" + w.slots[b].name + "' is already held by '" +
                w.slots[w.slots[b].held_by].name + "'");
  }
  if (w.slots[h].holding != kNone && w.slots[h].holding != b) {
    return fail("grab: the hand '" + w.slots[h].name + "' already holds '" +
                w.slots[w.slots[h].holding].name + "'");
  }
  w.slots[h].holding = b;
  w.slots[b].held_by = h;
  w.slots[h].hold_offset = w.states[h].pose.inverse() * w.states[b].pose;
  w.wake(b);
  return {};
}

Result<void> World::release(ModelId hand, float max_speed) {
  Impl& w = *impl_;
  const std::uint32_t h = w.slot_of(hand);
  if (h == kNone) return fail("release: no such model (stale or null id)");
  const std::uint32_t b = w.slots[h].holding;
  if (b == kNone) return fail("release: the hand '" + w.slots[h].name + "' holds nothing");
  w.slots[h].holding = kNone;
  w.slots[b].held_by = kNone;
  // The throw: the hand's velocity at the body's centre of mass, capped.
  BodyState& bs = w.states[b];
  const BodyState& hs = w.states[h];
  const Vec3 com = bs.pose.apply(w.slots[b].com_local);
  const Vec3 hand_com = hs.pose.apply(w.slots[h].com_local);
  Vec3 v = hs.v + glm::cross(hs.w, com - hand_com);
  const float speed = glm::length(v);
  if (std::isfinite(max_speed) && max_speed >= 0 && speed > max_speed) v *= max_speed / speed;
  bs.v = v;
  bs.w = hs.w;
  w.wake(b);
  return {};
}

std::optional<ModelId> World::held_by(ModelId hand) const {
  const std::uint32_t h = impl_->slot_of(hand);
  if (h == kNone || impl_->slots[h].holding == kNone) return std::nullopt;
  return impl_->id_of(impl_->slots[h].holding);
}

// --- the step ---

void World::set_jobs(sim::JobRunner* jobs) {
  impl_->jobs = jobs;
}

void World::step(float dt) {
  Impl& w = *impl_;
  w.moved.clear();
  w.woke.clear();
  w.slept.clear();
  w.begun.clear();
  w.ended.clear();
  w.profile = {};
  if (!(dt > 0) || !std::isfinite(dt)) return;
  w.dynamics_step(dt);
  ++w.tick;
}

std::uint64_t World::tick() const {
  return impl_->tick;
}
const StepProfile& World::profile() const {
  return impl_->profile;
}
std::span<const ModelId> World::moved() const {
  return impl_->moved;
}
std::span<const ContactEvent> World::contacts_begun() const {
  return impl_->begun;
}
std::span<const ContactEvent> World::contacts_ended() const {
  return impl_->ended;
}
std::span<const ModelId> World::woke() const {
  return impl_->woke;
}
std::span<const ModelId> World::slept() const {
  return impl_->slept;
}

// --- snapshot, restore, hash ---

namespace {

struct Writer {
  std::vector<std::uint8_t>& out;
  template <class T>
  void put(const T& v) {
    static_assert(std::is_trivially_copyable_v<T>);
    const auto* p = reinterpret_cast<const std::uint8_t*>(&v);
    out.insert(out.end(), p, p + sizeof(T));
  }
};

struct Reader {
  const std::vector<std::uint8_t>& in;
  std::size_t at = 0;
  bool ok = true;
  template <class T>
  T get() {
    T v{};
    if (at + sizeof(T) > in.size()) {
      ok = false;
      return v;
    }
    std::memcpy(&v, in.data() + at, sizeof(T));
    at += sizeof(T);
    return v;
  }
};

constexpr std::uint32_t kSnapshotMagic = 0x56575333;  // "VWS3": the manifold cache added

}  // namespace

WorldSnapshot World::snapshot() const {
  const Impl& w = *impl_;
  WorldSnapshot s;
  s.tick = w.tick;
  Writer wr{s.bytes};
  wr.put(kSnapshotMagic);
  wr.put(w.tick);
  wr.put(static_cast<std::uint32_t>(w.slots.size()));
  for (std::size_t i = 0; i < w.slots.size(); ++i) {
    const Slot& sl = w.slots[i];
    wr.put(sl.generation);
    wr.put(static_cast<std::uint8_t>(sl.alive));
    if (!sl.alive) continue;
    wr.put(w.states[i]);
    wr.put(static_cast<std::uint8_t>(sl.sleeping));
    wr.put(sl.sleep_timer);
    wr.put(sl.push_excess);  // a slow push's build-up (islands.cpp wake_pushed)
    wr.put(static_cast<std::uint8_t>(sl.has_target));
    wr.put(static_cast<std::uint8_t>(sl.target_driven));
    wr.put(sl.target);
    wr.put(sl.holding);
    wr.put(sl.held_by);
    wr.put(sl.hold_offset);
  }
  w.contacts->save(s.bytes);
  return s;
}

Result<void> World::restore(const WorldSnapshot& snap) {
  Impl& w = *impl_;
  Reader rd{snap.bytes};
  if (rd.get<std::uint32_t>() != kSnapshotMagic) return fail("restore: not a world snapshot");
  const auto tick = rd.get<std::uint64_t>();
  const auto count = rd.get<std::uint32_t>();
  if (!rd.ok || count != w.slots.size()) {
    return fail("restore: the snapshot is of a world with other models (" + std::to_string(count) +
                " slots, this world has " + std::to_string(w.slots.size()) + ")");
  }
  // Read everything first: a bad snapshot leaves the world as it was.
  std::vector<Slot> slots = w.slots;
  std::vector<BodyState> states = w.states;
  for (std::size_t i = 0; i < slots.size(); ++i) {
    const auto gen = rd.get<std::uint32_t>();
    const bool alive = rd.get<std::uint8_t>() != 0;
    if (gen != slots[i].generation || alive != slots[i].alive) {
      return fail("restore: model slot " + std::to_string(i) + " differs from the snapshot's");
    }
    if (!alive) continue;
    states[i] = rd.get<BodyState>();
    slots[i].sleeping = rd.get<std::uint8_t>() != 0;
    slots[i].sleep_timer = rd.get<float>();
    slots[i].push_excess = rd.get<float>();
    slots[i].has_target = rd.get<std::uint8_t>() != 0;
    slots[i].target_driven = rd.get<std::uint8_t>() != 0;
    slots[i].target = rd.get<Pose>();
    slots[i].holding = rd.get<std::uint32_t>();
    slots[i].held_by = rd.get<std::uint32_t>();
    slots[i].hold_offset = rd.get<Pose>();
    slots[i].moved_since_commit = true;
  }
  if (!rd.ok) return fail("restore: the snapshot is truncated");
  ContactCache cache;
  if (!cache.load(snap.bytes, rd.at))
    return fail("restore: the snapshot's contact cache is corrupt");
  w.slots = std::move(slots);
  w.states = std::move(states);
  *w.contacts = std::move(cache);
  w.tick = tick;
  w.embree_commit();
  return {};
}

std::uint64_t World::state_hash() const {
  // FNV-1a over the bit patterns: any difference in any bit of the state changes the hash.
  const Impl& w = *impl_;
  std::uint64_t h = 0xcbf29ce484222325ull;
  auto mix = [&h](const void* data, std::size_t n) {
    const auto* p = static_cast<const std::uint8_t*>(data);
    for (std::size_t i = 0; i < n; ++i) h = (h ^ p[i]) * 0x100000001b3ull;
  };
  mix(&w.tick, sizeof w.tick);
  for (std::size_t i = 0; i < w.slots.size(); ++i) {
    if (!w.slots[i].alive) continue;
    const BodyState& s = w.states[i];
    const float f[13] = {s.pose.q.a, s.pose.q.b, s.pose.q.c, s.pose.q.d, s.pose.p.x,
                         s.pose.p.y, s.pose.p.z, s.v.x,      s.v.y,      s.v.z,
                         s.w.x,      s.w.y,      s.w.z};
    mix(f, sizeof f);
    const std::uint8_t sleeping = w.slots[i].sleeping;
    mix(&sleeping, 1);
  }
  return h;
}

}  // namespace vw
