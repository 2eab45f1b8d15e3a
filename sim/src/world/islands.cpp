// Islands and sleep: touching dynamic bodies fall asleep together.
#include <numeric>

#include "step.hpp"

namespace vw::dyn {

// Islands of touching dynamic bodies fall asleep together once all of them have been slow
// for sleep_time; one held or fast body, or a moving kinematic one, keeps its island awake.

void Step::sleep() {
  const std::size_t n = bodies.size();
  std::vector<std::uint32_t> parent(n);
  std::iota(parent.begin(), parent.end(), 0u);
  auto root = [&parent](std::uint32_t x) {
    while (parent[x] != x) x = parent[x] = parent[parent[x]];
    return x;
  };
  std::vector<std::uint8_t> keep_awake(n, 0);
  for (const Manifold& m : manifolds) {
    if (!m.touching || m.b == kNone) continue;
    const bool da = bodies[m.a].dynamic, db = bodies[m.b].dynamic;
    if (da && db) {
      parent[root(m.a)] = root(m.b);
    } else if (da && !db && moving_kinematic(bodies[m.b].slot)) {
      keep_awake[m.a] = 1;
    } else if (db && !da && moving_kinematic(bodies[m.a].slot)) {
      keep_awake[m.b] = 1;
    }
  }
  std::vector<float> island_min(n, 1e30f);
  for (std::uint32_t i = 0; i < n; ++i) {
    SolverBody& b = bodies[i];
    if (!b.dynamic) continue;
    Slot& s = w.slots[b.slot];
    const BodyState& st = w.states[b.slot];
    const bool slow =
        glm::length(st.v) < w.def.sleep_linear && glm::length(st.w) < w.def.sleep_angular;
    s.sleep_timer = slow && !keep_awake[i] && s.held_by == kNone ? s.sleep_timer + dt : 0.0f;
    island_min[root(i)] = std::min(island_min[root(i)], s.sleep_timer);
  }
  for (std::uint32_t i = 0; i < n; ++i) {
    SolverBody& b = bodies[i];
    if (!b.dynamic || island_min[root(i)] < w.def.sleep_time) continue;
    Slot& s = w.slots[b.slot];
    s.sleeping = true;
    w.states[b.slot].v = Vec3(0.0f);
    w.states[b.slot].w = Vec3(0.0f);
    w.slept.push_back(w.id_of(b.slot));
  }
}

}  // namespace vw::dyn
