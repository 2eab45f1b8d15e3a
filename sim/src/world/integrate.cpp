// Integration: kinematic targets to velocities, gravity and the gyroscopic term, held bodies,
// positions and rotations, and the write-back of the solver bodies into the world.
#include "step.hpp"

namespace vw::dyn {

void Step::kinematic_velocities() {
  for (std::uint32_t i = 0; i < w.slots.size(); ++i) {
    Slot& s = w.slots[i];
    if (!s.alive || s.kind != ModelKind::Kinematic) continue;
    BodyState& st = w.states[i];
    if (!s.has_target) {
      if (s.target_driven) st.v = Vec3(0.0f), st.w = Vec3(0.0f);
      s.target_driven = false;
      continue;
    }
    s.target_driven = true;
    const Vec3 c0 = st.pose.apply(s.com_local), c1 = s.target.apply(s.com_local);
    st.v = (c1 - c0) / dt;
    Quat dq = s.target.q * conjugate(st.pose.q);
    if (dq.a < 0) dq = -dq;
    const AxisAngle aa = to_axis_angle(dq);
    st.w = aa.axis_defined ? aa.axis * (aa.angle / dt) : Vec3(0.0f);
  }
}

void Step::drive_held(float h) {
  for (std::uint32_t i = 0; i < w.slots.size(); ++i) {
    const Slot& hand = w.slots[i];
    if (!hand.alive || hand.holding == kNone || body_of[i] == kNone) continue;
    const std::uint32_t bi = body_of[hand.holding];
    if (bi == kNone) continue;
    const SolverBody& H = bodies[body_of[i]];
    SolverBody& B = bodies[bi];
    // Where the hand carries the body by the end of this substep.
    const Vec3 hx = H.x + H.v * h;
    Quat hq = H.q;
    integrate_rotation(hq, H.w, h);
    const Pose hand_pose{hq, hx - rotate(hq, w.slots[i].com_local)};
    const Pose target = hand_pose * hand.hold_offset;
    const Vec3 tx = target.apply(w.slots[hand.holding].com_local);
    Vec3 v = (tx - B.x) / h;
    const float speed = glm::length(v);
    if (speed > 20.0f) v *= 20.0f / speed;
    Quat dq = target.q * conjugate(B.q);
    if (dq.a < 0) dq = -dq;
    const AxisAngle aa = to_axis_angle(dq);
    Vec3 om = aa.axis_defined ? aa.axis * (aa.angle / h) : Vec3(0.0f);
    const float spin = glm::length(om);
    if (spin > 30.0f) om *= 30.0f / spin;
    B.v = v;
    B.w = om;
  }
}

// normalize((1, h w / 2) q): the Cayley map, the rotation that matches the implicit midpoint
// rule of gyroscopic() exactly (a free body's world angular momentum stays put).

void Step::integrate_rotation(Quat& q, const Vec3& om, float h) {
  const Quat dq = Quat{0, om.x, om.y, om.z} * q;
  q = normalize_fast(
      {q.a + 0.5f * h * dq.a, q.b + 0.5f * h * dq.b, q.c + 0.5f * h * dq.c, q.d + 0.5f * h * dq.d});
}

// The gyroscopic term -w x (I w), implicit: Euler's equations in the body frame by the
// implicit midpoint rule, I (w1 - w0) = -h wm x (I wm) with wm = (w0 + w1) / 2 (three Newton
// steps; Bullet and Jolt take one backward-Euler step, which bleeds energy). The rule keeps
// the free body's rotational energy and |L| exactly, and it is the Cayley rotation by wm
// (integrate_rotation's update) that keeps L fixed as a world vector too. So the rotation
// uses wm (turn_offset carries it past the solver's change), and the new velocity is stored
// in the world at the rotation the body will have. A last rescale keeps rounding from ever
// adding energy. A spin about the intermediate axis flips (Dzhanibekov), the others hold.

void Step::gyroscopic(SolverBody& b, float h) {
  b.turn_offset = Vec3(0.0f);
  if (glm::dot(b.w, b.w) < 1e-8f) return;
  const Mat3& inertia = b.inertia_local;
  // An isotropic body (a sphere, a cube) has I w parallel to w: no gyroscopic torque.
  const float tol = 1e-6f * inertia[0][0];
  if (std::fabs(inertia[1][1] - inertia[0][0]) <= tol &&
      std::fabs(inertia[2][2] - inertia[0][0]) <= tol && std::fabs(inertia[0][1]) <= tol &&
      std::fabs(inertia[0][2]) <= tol && std::fabs(inertia[1][2]) <= tol) {
    return;
  }
  const Mat3 r0 = to_matrix(b.q);
  const Vec3 w0 = glm::transpose(r0) * b.w;
  Vec3 w1 = w0;
  for (int k = 0; k < 3; ++k) {
    const Vec3 wm = 0.5f * (w0 + w1);
    const Vec3 iwm = inertia * wm;
    const Vec3 f = inertia * (w1 - w0) + h * glm::cross(wm, iwm);
    const Mat3 jac = inertia + (0.5f * h) * (skew(wm) * inertia - skew(iwm));
    w1 -= glm::inverse(jac) * f;
  }
  const float e0 = glm::dot(w0, inertia * w0), e1 = glm::dot(w1, inertia * w1);
  if (e1 > e0 && e1 > 0) w1 *= std::sqrt(e0 / e1);
  const Vec3 turn = r0 * (0.5f * (w0 + w1));  // world frame
  Quat q1 = b.q;
  integrate_rotation(q1, turn, h);
  b.w = rotate(q1, w1);
  b.turn_offset = turn - b.w;
}

// skew(a) b = a x b.

Mat3 Step::skew(const Vec3& a) {
  return Mat3(Vec3(0, a.z, -a.y), Vec3(-a.z, 0, a.x), Vec3(a.y, -a.x, 0));
}

void Step::integrate_velocities(float h) {
  const Vec3 g = w.def.gravity;
  for (SolverBody& b : bodies) {
    if (!b.dynamic) continue;
    b.v += g * h;
    if (w.slots[b.slot].held_by == kNone) gyroscopic(b, h);
  }
}

void Step::integrate_positions(float h) {
  const Vec3 g = w.def.gravity;
  const float vmax = w.def.max_linear_speed;
  for (SolverBody& b : bodies) {
    if (b.frozen) continue;  // asleep: stays exactly where it is
    b.x_sub = b.x;
    b.q_sub = b.q;
    if (b.dynamic) {
      const float speed = glm::length(b.v);
      if (speed > vmax) b.v *= vmax / speed;
      const float spin = glm::length(b.w);
      if (spin > kMaxAngularSpeed) b.w *= kMaxAngularSpeed / spin;
    }
    // A body that touches nothing integrates gravity exactly (x += v0 h + g h^2 / 2), so free
    // flight follows the parabola; touching bodies use semi-implicit Euler, as the solver.
    const bool free = b.dynamic && !b.touched && w.slots[b.slot].held_by == kNone;
    b.x += (free ? b.v - 0.5f * h * g : b.v) * h;
    integrate_rotation(b.q, b.w + b.turn_offset, h);
    b.dq = b.q * conjugate(b.q0);
    if (!b.round) b.turn = to_matrix(b.dq);
    update_turn(b);
  }
}

void Step::write_back() {
  for (const SolverBody& b : bodies) {
    if (b.frozen) continue;
    Slot& s = w.slots[b.slot];
    BodyState& st = w.states[b.slot];
    Pose next{b.q, b.x - rotate(b.q, s.com_local)};
    if (s.kind == ModelKind::Kinematic && s.has_target) {
      next = s.target;  // exactly where it was sent
      s.has_target = false;
    }
    const bool moved = !(next.p == st.pose.p && next.q == st.pose.q);
    st.pose = next;
    st.v = b.v;
    st.w = b.w;
    if (s.kind == ModelKind::Kinematic && !moved) st.v = Vec3(0.0f), st.w = Vec3(0.0f);
    if (moved) {
      s.moved_since_commit = true;
      w.moved.push_back(w.id_of(b.slot));
    }
  }
}

}  // namespace vw::dyn
