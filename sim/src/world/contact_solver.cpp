// Contact solver: soft-step sequential impulses over the manifolds (contact rows, warm start,
// Coulomb friction, speculative contacts, relax, restitution) and the impulses kept for the next
// step.
#include <iterator>

#include "step.hpp"

namespace vw::dyn {

// --- the solver ------------------------------------------------------------------------------

void Step::prepare() {
  // Warm starting: the cache is sorted by key; look each point up.
  const auto& cache = w.contacts->impulses;
  for (Manifold& m : manifolds) {
    SolverBody& A = bodies[m.a];
    const SolverBody* B = m.b == kNone ? nullptr : &bodies[m.b];
    const float ma = A.inv_mass, mb = B ? B->inv_mass : 0.0f;
    const Mat3 ia = A.inv_inertia, ib = B ? B->inv_inertia : Mat3(0.0f);
    // Rolling resistance of the sphere(s) in the pair (the larger of the two).
    const Material& mat_a = w.slots[m.slot_a].material;
    const Material& mat_b = w.slots[m.slot_b].material;
    const float radius_a = A.round ? w.meshes[w.slots[m.slot_a].mesh.slot()].radius : 0.0f;
    const float radius_b = B && B->round ? w.meshes[w.slots[m.slot_b].mesh.slot()].radius : 0.0f;
    m.rolling = std::max(mat_a.rolling_resistance * radius_a, mat_b.rolling_resistance * radius_b);
    if (m.rolling > 0 && m.count > 0) {
      const Mat3 k = ia + ib;
      if (glm::determinant(k) > 0) {
        m.rolling_mass = glm::inverse(k);
      } else {
        m.rolling = 0;
      }
    }
    auto hint = cache.end();  // a manifold's points are often next to each other in the cache
    for (std::uint32_t k = m.first; k < m.first + m.count; ++k) {
      ContactPoint& c = points[k];
      jacobians(m, c, c.anchor_a, c.anchor_b, ma, mb, ia, ib);
      c.relative_velocity = relative(m, c, 0);
      auto it = hint != cache.end() && hint->key == c.key
                    ? hint
                    : std::lower_bound(cache.begin(), cache.end(), c.key,
                                       [](const CachedImpulse& x, const FeatureKey& key) {
                                         return x.key < key;
                                       });
      if (it != cache.end() && it->key == c.key) {
        hint = it + 1;
        c.normal_impulse = it->normal;
        c.tangent_impulse[0] = glm::dot(it->tangent, m.t1);
        c.tangent_impulse[1] = glm::dot(it->tangent, m.t2);
      }
    }
  }
}

// The rows along n, t1, t2 of one point, with lever arms ra, rb from the centres of mass,
// and their effective masses.

void Step::jacobians(const Manifold& m, ContactPoint& c, const Vec3& ra, const Vec3& rb, float ma,
                     float mb, const Mat3& ia, const Mat3& ib) {
  const Vec3 dirs[3] = {m.n, m.t1, m.t2};
  float mass[3];
  for (int d = 0; d < 3; ++d) {
    Jacobian& j = c.j[d];
    j.ra = glm::cross(ra, dirs[d]);
    j.rb = glm::cross(rb, dirs[d]);
    j.ia = ia * j.ra;
    j.ib = ib * j.rb;
    const float kk = ma + mb + glm::dot(j.ra, j.ia) + glm::dot(j.rb, j.ib);
    mass[d] = kk > 0 ? 1.0f / kk : 0.0f;
  }
  c.normal_mass = mass[0];
  c.tangent_mass[0] = mass[1];
  c.tangent_mass[1] = mass[2];
}

// rad

void Step::refresh_turning(float h) {
  bool any = false;
  for (SolverBody& b : bodies) {
    b.turning = b.dynamic && glm::length(b.w) * h > kTurnPerSubstep;
    if (!b.turning) continue;
    any = true;
    const Mat3 r = to_matrix(b.q);
    b.inv_inertia = r * w.slots[b.slot].inv_inertia_local * glm::transpose(r);
  }
  if (!any) return;
  for (Manifold& m : manifolds) {
    SolverBody& A = bodies[m.a];
    SolverBody* B = m.b == kNone ? nullptr : &bodies[m.b];
    if (m.sphere_a > 0 || (!A.turning && !(B && B->turning))) continue;
    for (std::uint32_t k = m.first; k < m.first + m.count; ++k) {
      ContactPoint& c = points[k];
      const Vec3 ra = A.lever(c.anchor_a);
      const Vec3 rb = B ? B->lever(c.anchor_b) : Vec3(0.0f);
      jacobians(m, c, ra, rb, A.inv_mass, B ? B->inv_mass : 0.0f, A.inv_inertia,
                B ? B->inv_inertia : Mat3(0.0f));
    }
  }
}

// Two spheres touch along the line of centres at the time they touch, not at the step's
// start: a glancing pair's normal turns as they approach. Each substep takes it where the
// spheres will meet within the substep (the time of impact at their current velocities),
// else where they are. Once the contact has pushed, its normal stays for the rest of the step,
// restitution included: an impact is one impulse along one normal, not a slide around the
// other sphere. The friction impulse keeps its world direction.

void Step::refresh_sphere_normals(float h) {
  for (Manifold& m : manifolds) {
    if (m.edge_geom != kNone) {
      refresh_edge_normal(m);
      continue;
    }
    if (m.sphere_a == 0 || m.count != 1 || points[m.first].max_normal_impulse > 0) continue;
    const SolverBody& A = bodies[m.a];
    const SolverBody& B = bodies[m.b];
    Vec3 d = B.x - A.x;
    const Vec3 u = B.v - A.v;
    const float reach = m.sphere_a + m.sphere_b;
    const float qa = glm::dot(u, u), qb = 2 * glm::dot(d, u), qc = glm::dot(d, d) - reach * reach;
    const float disc = qb * qb - 4 * qa * qc;
    // The linear speculative bound would push a glancing pair early, along a wrong normal.
    m.apart = qc > 0;
    if (qc > 0 && qb < 0 && disc >= 0) {
      const float toi = (-qb - std::sqrt(disc)) / (2 * qa);
      if (toi <= h) d += u * toi, m.apart = false;
    }
    const float len = glm::length(d);
    if (len < 1e-9f) continue;
    turn_normal(m, d / len, m.sphere_a * (d / len), -m.sphere_b * (d / len));
  }
}

// The single-point manifold m's normal turned to n with lever arms ra, rb: the friction
// impulse keeps its world direction, the rows are re-taken.

void Step::turn_normal(Manifold& m, const Vec3& n, const Vec3& ra, const Vec3& rb) {
  const SolverBody& A = bodies[m.a];
  const SolverBody* B = m.b == kNone ? nullptr : &bodies[m.b];
  ContactPoint& c = points[m.first];
  const Vec3 friction = c.tangent_impulse[0] * m.t1 + c.tangent_impulse[1] * m.t2;
  m.n = n;
  tangents(m.n, m.t1, m.t2);
  c.tangent_impulse[0] = glm::dot(friction, m.t1);
  c.tangent_impulse[1] = glm::dot(friction, m.t2);
  c.anchor_a = ra;
  c.anchor_b = rb;
  jacobians(m, c, ra, rb, A.inv_mass, B ? B->inv_mass : 0.0f, A.inv_inertia,
            B ? B->inv_inertia : Mat3(0.0f));
}

// A sphere at a stationary edge or corner turns about it: its normal is the line from its
// centre to the closest point of the triangle now, not where the step began (held, that plane
// lifts a ball sliding over a step's edge off its circle early). Unlike two spheres' impact,
// this is a lasting contact: re-taken every substep, pushing or not.

void Step::refresh_edge_normal(Manifold& m) {
  const SolverBody& A = bodies[m.a];
  const Vec3 centre = A.x;
  m.edge_point = static_closest(m.edge_geom, m.edge_prim[0], centre);
  if (m.edge_prim[1] != m.edge_prim[0]) {
    const Vec3 other = static_closest(m.edge_geom, m.edge_prim[1], centre);
    if (glm::distance(other, centre) < glm::distance(m.edge_point, centre)) m.edge_point = other;
  }
  const Vec3 d = m.edge_point - centre;
  const float len = glm::length(d);
  if (len >= 1e-6f) turn_normal(m, d / len, d, Vec3(0.0f));
}

// Bodies with a contact (even a speculative one) this step; the others are in free flight.

void Step::mark_touched() {
  for (const Manifold& m : manifolds) {
    if (m.count == 0) continue;
    bodies[m.a].touched = true;
    if (m.b != kNone) bodies[m.b].touched = true;
  }
}

// Relative velocity of B against A at the point along direction d (0 = n, 1 = t1, 2 = t2).

float Step::relative(const Manifold& m, const ContactPoint& c, int d) const {
  const Vec3& dir = d == 0 ? m.n : d == 1 ? m.t1 : m.t2;
  const SolverBody& A = bodies[m.a];
  float v = -glm::dot(A.v, dir) - glm::dot(A.w, c.j[d].ra);
  if (m.b != kNone) {
    const SolverBody& B = bodies[m.b];
    v += glm::dot(B.v, dir) + glm::dot(B.w, c.j[d].rb);
  }
  return v;
}

// Impulses l[0] n + l[1] t1 + l[2] t2 on B, and their opposite on A.

void Step::apply(const Manifold& m, const ContactPoint& c, float ln, float l1, float l2) {
  const Vec3 p = ln * m.n + l1 * m.t1 + l2 * m.t2;
  SolverBody& A = bodies[m.a];
  A.v -= A.inv_mass * p;
  A.w -= ln * c.j[0].ia + l1 * c.j[1].ia + l2 * c.j[2].ia;
  if (m.b != kNone) {
    SolverBody& B = bodies[m.b];
    B.v += B.inv_mass * p;
    B.w += ln * c.j[0].ib + l1 * c.j[1].ib + l2 * c.j[2].ib;
  }
}

void Step::warm_start() {
  for (Manifold& m : manifolds) {
    if (m.apart) continue;
    for (std::uint32_t k = m.first; k < m.first + m.count; ++k) {
      const ContactPoint& c = points[k];
      if (c.normal_impulse == 0 && c.tangent_impulse[0] == 0 && c.tangent_impulse[1] == 0) {
        continue;  // nothing to apply
      }
      apply(m, c, c.normal_impulse, c.tangent_impulse[0], c.tangent_impulse[1]);
    }
    if (m.rolling > 0) {  // the rolling resistance's angular impulse of the last substep
      bodies[m.a].w -= bodies[m.a].inv_inertia * m.rolling_impulse;
      if (m.b != kNone) bodies[m.b].w += bodies[m.b].inv_inertia * m.rolling_impulse;
    }
  }
}

float Step::separation(const Manifold& m, const ContactPoint& c) const {
  const SolverBody& A = bodies[m.a];
  if (m.sphere_a > 0) return glm::distance(A.x, bodies[m.b].x) - m.sphere_a - m.sphere_b;
  if (m.edge_geom != kNone) return glm::distance(A.x, m.edge_point) - m.edge_radius;
  const Vec3 pa = A.x + A.lever(c.anchor_a);
  Vec3 pb;
  if (m.b == kNone) {
    pb = A.x0 + c.anchor_a;  // the stationary side stays where it was
  } else {
    const SolverBody& B = bodies[m.b];
    pb = B.x + B.lever(c.anchor_b);
  }
  return glm::dot(pb - pa, m.n) + c.base_separation;
}

// The angular impulse against B's spin relative to A, up to the limit of rolling resistance
// (`normal`: the manifold's normal impulse, summed over its points).

void Step::roll_resistance(Manifold& m, float normal) {
  SolverBody& A = bodies[m.a];
  SolverBody* B = m.b == kNone ? nullptr : &bodies[m.b];
  const Vec3 spin = (B ? B->w : Vec3(0.0f)) - A.w;
  const Vec3 before = m.rolling_impulse;
  Vec3 next = before - m.rolling_mass * spin;
  const float limit = m.rolling * normal, len = glm::length(next);
  if (len > limit) next *= len > 0 ? limit / len : 0.0f;
  m.rolling_impulse = next;
  const Vec3 delta = next - before;
  A.w -= A.inv_inertia * delta;
  if (B) B->w += B->inv_inertia * delta;
}

// The inner loop: each manifold's two bodies' velocities held in locals over its points (the
// same arithmetic, in the same order, as relative() and apply(), so the same bits), the rolling
// resistance's normal impulse summed on the way.

void Step::solve(float h, bool use_bias) {
  const float hz = std::min(w.def.contact_hertz, 0.25f / h);
  const float omega = 2 * kPi * hz, zeta = w.def.contact_damping;
  const float a1 = 2 * zeta + h * omega, a2 = h * omega * a1, a3 = 1 / (1 + a2);
  const float bias_rate = omega / a1, mass_scale = a2 * a3, impulse_scale = a3;
  const float max_push = w.def.max_push_speed;
  for (Manifold& m : manifolds) {
    if (m.apart) continue;
    SolverBody& A = bodies[m.a];
    SolverBody* B = m.b == kNone ? nullptr : &bodies[m.b];
    const Vec3 n = m.n, t1 = m.t1, t2 = m.t2;
    const float ima = A.inv_mass, imb = B ? B->inv_mass : 0.0f;
    Vec3 va = A.v, wa = A.w;
    Vec3 vb = B ? B->v : Vec3(0.0f), wb = B ? B->w : Vec3(0.0f);
    // relative(): B's velocity against A's at the point along dir.
    auto rel = [&](const Vec3& dir, const Jacobian& j) {
      float v = -glm::dot(va, dir) - glm::dot(wa, j.ra);
      if (B) v += glm::dot(vb, dir) + glm::dot(wb, j.rb);
      return v;
    };
    ContactPoint* const first = points.data() + m.first;
    ContactPoint* const last = first + m.count;
    // separation(), inline: spheres' and stationary edges' one distance for all the points
    // (the positions do not change within a pass), else each point's levers.
    const bool one_distance = m.count > 0 && (m.sphere_a > 0 || m.edge_geom != kNone);
    const float s_all = one_distance ? separation(m, *first) : 0.0f;
    float normal_sum = 0;
    for (ContactPoint* c = first; c != last; ++c) {
      float s = s_all;
      if (!one_distance) {
        const Vec3 pa = A.x + A.lever(c->anchor_a);
        const Vec3 pb = B ? B->x + B->lever(c->anchor_b) : A.x0 + c->anchor_a;
        s = glm::dot(pb - pa, n) + c->base_separation;
      }
      float bias = 0, ms = 1, is = 0;
      if (s > 0) {
        bias = s / h;  // speculative: may close the gap, not more
      } else if (use_bias) {
        bias = std::max(bias_rate * s, -max_push);
        ms = mass_scale;
        is = impulse_scale;
      }
      const float vn = rel(n, c->j[0]);
      // Until the contact first pushes, remember the approach speed: restitution bounces
      // with the speed at impact, not the speed at the start of the step.
      if (use_bias && c->max_normal_impulse == 0) c->relative_velocity = vn;
      float impulse = -c->normal_mass * ms * (vn + bias) - is * c->normal_impulse;
      const float next = std::max(c->normal_impulse + impulse, 0.0f);
      impulse = next - c->normal_impulse;
      c->normal_impulse = next;
      c->max_normal_impulse = std::max(c->max_normal_impulse, impulse);
      normal_sum += next;
      const Vec3 p = impulse * n;
      va -= ima * p;
      wa -= impulse * c->j[0].ia;
      if (B) {
        vb += imb * p;
        wb += impulse * c->j[0].ib;
      }
    }
    for (ContactPoint* c = first; c != last; ++c) {
      // A point that does not push has no friction: with nothing held from before either, its
      // rows would change nothing (a speculative contact in a settling pile).
      if (c->normal_impulse == 0 && c->tangent_impulse[0] == 0 && c->tangent_impulse[1] == 0) {
        continue;
      }
      const float limit = m.friction * c->normal_impulse;
      float l1 = c->tangent_impulse[0] - c->tangent_mass[0] * rel(t1, c->j[1]);
      float l2 = c->tangent_impulse[1] - c->tangent_mass[1] * rel(t2, c->j[2]);
      const float len2 = l1 * l1 + l2 * l2;
      if (len2 > limit * limit && len2 > 0) {  // Coulomb's cone
        const float len = std::sqrt(len2);
        l1 *= limit / len;
        l2 *= limit / len;
      }
      const float d1 = l1 - c->tangent_impulse[0], d2 = l2 - c->tangent_impulse[1];
      c->tangent_impulse[0] = l1;
      c->tangent_impulse[1] = l2;
      const Vec3 p = d1 * t1 + d2 * t2;
      va -= ima * p;
      wa -= d1 * c->j[1].ia + d2 * c->j[2].ia;
      if (B) {
        vb += imb * p;
        wb += d1 * c->j[1].ib + d2 * c->j[2].ib;
      }
    }
    A.v = va;
    A.w = wa;
    if (B) {
      B->v = vb;
      B->w = wb;
    }
    if (m.rolling > 0 && m.count > 0) roll_resistance(m, normal_sum);
  }
}

void Step::restitution() {
  for (Manifold& m : manifolds) {
    if (m.restitution == 0) continue;
    for (std::uint32_t k = m.first; k < m.first + m.count; ++k) {
      ContactPoint& c = points[k];
      if (c.relative_velocity > -w.def.restitution_threshold || c.max_normal_impulse == 0) {
        continue;
      }
      const float vn = relative(m, c, 0);
      float impulse = -c.normal_mass * (vn + m.restitution * c.relative_velocity);
      const float next = std::max(c.normal_impulse + impulse, 0.0f);
      impulse = next - c.normal_impulse;
      c.normal_impulse = next;
      apply(m, c, impulse, 0, 0);
    }
  }
}

// The normal impulse each manifold on a sleeping body gave this substep, for wake_pushed.

void Step::tally_pushes() {
  for (std::uint32_t i : frozen_manifolds) {
    Manifold& m = manifolds[i];
    for (std::uint32_t k = m.first; k < m.first + m.count; ++k)
      m.pushed += points[k].normal_impulse;
  }
}

void Step::store_and_events() {
  ContactCache& cache = *w.contacts;
  cache.impulses.clear();
  std::vector<std::uint64_t>& touching = w.scratch->touching;
  touching.clear();
  for (const Manifold& m : manifolds) {
    for (std::uint32_t k = m.first; k < m.first + m.count; ++k) {
      const ContactPoint& c = points[k];
      cache.impulses.push_back(
          {c.key, c.normal_impulse, c.tangent_impulse[0] * m.t1 + c.tangent_impulse[1] * m.t2});
    }
    if (m.touching) {
      touching.push_back(pair_key(std::min(m.slot_a, m.slot_b), std::max(m.slot_a, m.slot_b)));
    }
  }
  std::sort(cache.impulses.begin(), cache.impulses.end(),
            [](const CachedImpulse& x, const CachedImpulse& y) { return x.key < y.key; });
  cache.manifolds.clear();
  for (const Manifold& m : manifolds) {
    if (m.cached != kNone) cache.manifolds.push_back(built[m.cached]);
  }
  std::sort(cache.manifolds.begin(), cache.manifolds.end(),
            [](const CachedManifold& x, const CachedManifold& y) { return x.pair < y.pair; });
  // One a body, in slot order already (static_contacts_all takes the bodies in order).
  cache.statics.assign(built_statics.begin(), built_statics.end());
  std::sort(touching.begin(), touching.end());
  touching.erase(std::unique(touching.begin(), touching.end()), touching.end());
  // Pairs of sleeping bodies keep touching while they sleep.
  for (std::uint64_t k : cache.touching) {
    const auto a = static_cast<std::uint32_t>(k >> 32), b = static_cast<std::uint32_t>(k);
    const bool keep = a < w.slots.size() && b < w.slots.size() && w.slots[a].alive &&
                      w.slots[b].alive &&
                      (w.slots[a].sleeping || w.slots[a].kind == ModelKind::Stationary) &&
                      (w.slots[b].sleeping || w.slots[b].kind == ModelKind::Stationary);
    if (keep) touching.push_back(k);
  }
  std::sort(touching.begin(), touching.end());
  touching.erase(std::unique(touching.begin(), touching.end()), touching.end());
  auto event = [this](std::uint64_t k) {
    return ContactEvent{w.id_of(static_cast<std::uint32_t>(k >> 32)),
                        w.id_of(static_cast<std::uint32_t>(k))};
  };
  std::vector<std::uint64_t>& diff = w.scratch->diff;
  diff.clear();
  std::set_difference(touching.begin(), touching.end(), cache.touching.begin(),
                      cache.touching.end(), std::back_inserter(diff));
  for (std::uint64_t k : diff) w.begun.push_back(event(k));
  diff.clear();
  std::set_difference(cache.touching.begin(), cache.touching.end(), touching.begin(),
                      touching.end(), std::back_inserter(diff));
  for (std::uint64_t k : diff) {
    const auto a = static_cast<std::uint32_t>(k >> 32), b = static_cast<std::uint32_t>(k);
    if (a < w.slots.size() && b < w.slots.size() && w.slots[a].alive && w.slots[b].alive) {
      w.ended.push_back(event(k));
    }
  }
  cache.touching.swap(touching);  // the old list's storage is reused next step
}

}  // namespace vw::dyn
