// Broad phase: sweep and prune on x over the movable models' swept AABBs.
#include "step.hpp"

namespace vw::dyn {

// Sweep and prune on x over the movable models' swept AABBs. The order persists between
// steps, so the insertion sort does little work while the world changes slowly.

void Step::broad_phase() {
  auto& boxes = w.scratch->boxes;
  boxes.resize(w.slots.size());
  auto& order = w.sweep_order;
  std::size_t movable = 0;
  for (std::uint32_t i = 0; i < w.slots.size(); ++i) {
    const Slot& s = w.slots[i];
    if (!s.alive || s.kind == ModelKind::Stationary) continue;
    ++movable;
    const MeshData& m = w.meshes[s.mesh.slot()];
    const Pose& pose = w.states[i].pose;
    const Mat3 r = to_matrix(pose.q);
    const Vec3 c = pose.apply(0.5f * (m.aabb_min + m.aabb_max));
    const Vec3 h = 0.5f * (m.aabb_max - m.aabb_min);
    Vec3 e{0.0f};
    for (int k = 0; k < 3; ++k) e += glm::abs(r[k]) * h[k];
    const float grow = w.def.contact_margin + reach(i);
    boxes[i] = {c - e - grow, c + e + grow};
  }
  bool stale = order.size() != movable;
  for (std::size_t k = 0; k < order.size() && !stale; ++k) {
    const std::uint32_t i = order[k];
    stale = i >= w.slots.size() || !w.slots[i].alive || w.slots[i].kind == ModelKind::Stationary;
  }
  if (stale) {
    order.clear();
    for (std::uint32_t i = 0; i < w.slots.size(); ++i) {
      if (w.slots[i].alive && w.slots[i].kind != ModelKind::Stationary) order.push_back(i);
    }
  }
  auto before = [&boxes](std::uint32_t a, std::uint32_t b) {
    return boxes[a].lo.x < boxes[b].lo.x || (boxes[a].lo.x == boxes[b].lo.x && a < b);
  };
  for (std::size_t k = 1; k < order.size(); ++k) {
    const std::uint32_t x = order[k];
    std::size_t j = k;
    for (; j > 0 && before(x, order[j - 1]); --j) order[j] = order[j - 1];
    order[j] = x;
  }
  auto& sorted = w.scratch->sorted;
  sorted.resize(order.size());
  for (std::size_t k = 0; k < order.size(); ++k) {
    const SweepBox& b = boxes[order[k]];
    sorted[k] = {b.lo.x, b.hi.x, b.lo.y,   b.hi.y,
                 b.lo.z, b.hi.z, order[k], w.slots[order[k]].kind == ModelKind::Dynamic};
  }
  auto& overlaps = w.scratch->overlaps;
  overlaps.clear();
  for (std::size_t i = 0; i < sorted.size(); ++i) {
    const SortedBox& a = sorted[i];
    for (std::size_t j = i + 1; j < sorted.size(); ++j) {
      const SortedBox& b = sorted[j];
      if (b.lo_x > a.hi_x) break;
      if (a.hi_y < b.lo_y || b.hi_y < a.lo_y || a.hi_z < b.lo_z || b.hi_z < a.lo_z) continue;
      if (!a.dynamic && !b.dynamic) continue;  // kinematic against kinematic: nobody responds
      overlaps.emplace_back(std::min(a.slot, b.slot), std::max(a.slot, b.slot));
    }
  }
  // No sort needed: the sweep's order is itself a function of the state, so deterministic.
  active_pairs();
}

// The overlapping pairs with something that moves: an awake dynamic or a moving kinematic
// body. Again after waking bodies (their boxes have not changed).

void Step::active_pairs() {
  pairs.clear();
  for (auto [a, b] : w.scratch->overlaps) {
    if (awake_dynamic(a) || awake_dynamic(b) || moving_kinematic(a) || moving_kinematic(b)) {
      pairs.emplace_back(a, b);
    }
  }
}

}  // namespace vw::dyn
