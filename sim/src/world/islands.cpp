// Islands and sleep: each body's own sleep timer; slow bodies sleep once they rest on something
// that does not move (stationary geometry, a sleeping body, a kinematic body at rest), or with
// their whole island; sleeping bodies that awake ones push hard enough wake.
#include <numeric>

#include "step.hpp"

namespace vw::dyn {

// A sleeping body that awake bodies pushed with more than kWakeLoad times its own weight over
// the step wakes for the next one (a load it did not fall asleep under). Without gravity, any
// push wakes it. A push across gravity by a body that comes on at it (a body driven against
// it, slower than wake_speed but faster than kPushApproach x sleep_linear) is held by the
// sleeper's friction up to friction x weight; what goes beyond, summed over the
// steps the push goes on, wakes it once that is more momentum than wake_speed would give it
// (a sustained push moves a body that a single slow touch does not).

void Step::wake_pushed() {
  const float g = glm::length(w.def.gravity);
  const Vec3 down = g > 0 ? w.def.gravity / g : Vec3(0.0f);
  auto& across = w.scratch->pushed_across;  // (sleeper slot, push on it), in manifold order
  across.clear();
  for (std::uint32_t i : frozen_manifolds) {
    const Manifold& m = manifolds[i];
    const bool a_frozen = bodies[m.a].frozen;
    const std::uint32_t sleeper = a_frozen ? m.slot_a : m.slot_b;
    const float weight = g * dt / w.slots[sleeper].inv_mass;
    if (m.pushed > kWakeLoad * weight) w.wake(sleeper);
    // Only a body that comes on at the sleeper pushes it sideways; one leaning on it (a
    // pile's load, held by the sleeper's neighbours as much as its friction) does not.
    float approach = 0;
    for (std::uint32_t k = m.first; k < m.first + m.count; ++k) {
      approach = std::max(approach, -points[k].relative_velocity);
    }
    if (approach < kPushApproach * w.def.sleep_linear) continue;
    const Vec3 push = (a_frozen ? -m.n : m.n) * m.pushed;  // on the sleeper
    across.emplace_back(sleeper, push - down * glm::dot(push, down));
  }
  std::stable_sort(across.begin(), across.end(),
                   [](const auto& x, const auto& y) { return x.first < y.first; });
  std::size_t next = 0;  // into `across`, walked with the slots
  for (std::uint32_t slot = 0; slot < w.slots.size(); ++slot) {
    Slot& s = w.slots[slot];
    if (next == across.size() || across[next].first != slot) {
      s.push_excess = 0;  // not pushed this step: a push must go on to add up
      continue;
    }
    Vec3 sum(0.0f);
    for (; next < across.size() && across[next].first == slot; ++next) sum += across[next].second;
    const float held = s.material.friction * g * dt / s.inv_mass;
    const float excess = glm::length(sum) - held;
    s.push_excess = excess > 0 ? s.push_excess + excess : 0.0f;
    if (s.sleeping && s.push_excess > wake_speed() / s.inv_mass) {
      w.wake(slot);
      s.push_excess = 0;
    }
  }
}

// Every dynamic body counts its own time below the sleep thresholds. Those past sleep_time are
// ready; ready bodies that touch each other go to sleep together, once one of them rests on
// something that does not move, or when no awake body that is not ready touches them (an
// island at rest by itself). A held body, or one touching a moving kinematic body, is never
// ready. So a pile sleeps from the floor up while its last movers are still settling; those
// then meet sleeping bodies as immovable ones (narrow_phase freezes them).

void Step::sleep() {
  const std::size_t n = bodies.size();
  DynamicsScratch& scratch = *w.scratch;
  auto& keep_awake = scratch.keep_awake;
  auto& ready = scratch.ready;
  auto& supported = scratch.supported;
  auto& blocked = scratch.blocked;
  for (auto* flags : {&keep_awake, &ready, &supported, &blocked}) flags->assign(n, 0);
  for (const Manifold& m : manifolds) {
    if (!m.touching) continue;
    const bool da = bodies[m.a].dynamic, db = m.b != kNone && bodies[m.b].dynamic;
    if (da && !db && m.b != kNone && moving_kinematic(bodies[m.b].slot)) keep_awake[m.a] = 1;
    if (db && !da && moving_kinematic(bodies[m.a].slot)) keep_awake[m.b] = 1;
  }
  for (std::uint32_t i = 0; i < n; ++i) {
    SolverBody& b = bodies[i];
    if (!b.dynamic) continue;
    Slot& s = w.slots[b.slot];
    const BodyState& st = w.states[b.slot];
    const bool slow =
        glm::length(st.v) < w.def.sleep_linear && glm::length(st.w) < w.def.sleep_angular;
    s.sleep_timer = slow && !keep_awake[i] && s.held_by == kNone ? s.sleep_timer + dt : 0.0f;
    ready[i] = s.sleep_timer >= w.def.sleep_time;
  }
  auto& parent = scratch.parent;
  parent.resize(n);
  std::iota(parent.begin(), parent.end(), 0u);
  auto root = [&parent](std::uint32_t x) {
    while (parent[x] != x) x = parent[x] = parent[parent[x]];
    return x;
  };
  // A side that does not move: stationary geometry, a frozen body or a kinematic one at rest.
  auto still = [this](std::uint32_t body) {
    return body == kNone || bodies[body].frozen ||
           (!bodies[body].dynamic && !moving_kinematic(bodies[body].slot));
  };
  for (const Manifold& m : manifolds) {
    if (!m.touching) continue;
    const bool ra = bodies[m.a].dynamic && ready[m.a];
    const bool rb = m.b != kNone && bodies[m.b].dynamic && ready[m.b];
    if (ra && rb) {
      parent[root(m.a)] = root(m.b);
      continue;
    }
    if (ra) (still(m.b) ? supported : blocked)[m.a] = 1;
    if (rb) (still(m.a) ? supported : blocked)[m.b] = 1;
  }
  for (std::uint32_t i = 0; i < n; ++i) {
    if (!ready[i]) continue;
    supported[root(i)] |= supported[i];
    blocked[root(i)] |= blocked[i];
  }
  for (std::uint32_t i = 0; i < n; ++i) {
    if (!ready[i] || !bodies[i].dynamic) continue;
    const std::uint32_t r = root(i);
    if (!supported[r] && blocked[r]) continue;
    Slot& s = w.slots[bodies[i].slot];
    s.sleeping = true;
    w.states[bodies[i].slot].v = Vec3(0.0f);
    w.states[bodies[i].slot].w = Vec3(0.0f);
    w.slept.push_back(w.id_of(bodies[i].slot));
  }
}

}  // namespace vw::dyn
