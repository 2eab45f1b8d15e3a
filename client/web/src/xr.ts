// WebXR poses in the client's own chain (no DOM here: node tests import it). An immersive-vr
// session reports poses in its reference space (local-floor: y up from the floor, metres); the
// page places that space in the world by `origin` (the world pose of the reference space's
// origin: where the player stood, turned by their yaw, on the floor). Head and controllers
// become the same Input the desktop sends; each XRView's transform becomes that eye's T_eye by
// eyeTransform (the book's (3.36)), and its projectionMatrix is the eye's T_can as the browser
// measured the headset's asymmetric frustum (OpenGL clip convention, depth in [-1, 1]).
import type { Pose } from "./codec.js";
import { eyeTransform, rotation, type Mat4 } from "./view.js";

// The parts of XRRigidTransform / XRPose the mapping reads.
export interface XrVec { x: number; y: number; z: number }
export interface XrRigid { position: XrVec; orientation: XrVec & { w: number } }
export interface XrPoseLike { transform: XrRigid; linearVelocity?: XrVec | null }

// XR's quaternion (x, y, z, w) as ours (a, b, c, d) = (w, x, y, z).
export function fromXr(t: XrRigid): Pose {
  const o = t.orientation;
  return { q: [o.w, o.x, o.y, o.z], p: [t.position.x, t.position.y, t.position.z] };
}

// Quaternion product (3.26 of the book), q1 then applied after q2: R(q1 q2) = R(q1) R(q2).
export function qmul(a: readonly number[], b: readonly number[]): [number, number, number, number] {
  return [
    a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
    a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
    a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
    a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
  ];
}

export function rotate(q: readonly number[], v: readonly number[]): [number, number, number] {
  const r = rotation(q as [number, number, number, number]);
  return [r[0] * v[0] + r[1] * v[1] + r[2] * v[2], r[3] * v[0] + r[4] * v[1] + r[5] * v[2],
          r[6] * v[0] + r[7] * v[1] + r[8] * v[2]];
}

// a then b: the pose of a frame given in a's frame by b (T_a T_b).
export function compose(a: Pose, b: Pose): Pose {
  const q = qmul(a.q, b.q);
  const n = Math.hypot(...q);
  const p = rotate(a.q, b.p);
  return { q: q.map((x) => x / n) as Pose["q"], p: [a.p[0] + p[0], a.p[1] + p[1], a.p[2] + p[2]] };
}

export function inverse(a: Pose): Pose {
  const q: Pose["q"] = [a.q[0], -a.q[1], -a.q[2], -a.q[3]];
  const p = rotate(q, a.p);
  return { q, p: [-p[0], -p[1], -p[2]] };
}

// The reference space's placement: on the floor below the head, turned by the head's yaw.
export function xrOrigin(head: Pose, yaw: number): Pose {
  return { q: [Math.cos(yaw / 2), 0, Math.sin(yaw / 2), 0], p: [head.p[0], 0, head.p[2]] };
}

export interface XrInputs { head: Pose; left: Pose; right: Pose }

// The Input's three poses from an XR frame: the viewer's pose as the head, each controller's
// grip pose as that hand; a controller the frame does not track keeps `rest` (the hand where
// it was, so the server sees no jump).
export function xrInputs(origin: Pose, viewer: XrPoseLike, hands: { left?: XrPoseLike | null; right?: XrPoseLike | null },
                         rest: { left: Pose; right: Pose }): XrInputs {
  const world = (p: XrPoseLike) => compose(origin, fromXr(p.transform));
  return {
    head: world(viewer),
    left: hands.left ? world(hands.left) : rest.left,
    right: hands.right ? world(hands.right) : rest.right,
  };
}

// A controller's velocity in the world (m/s) from XRPose.linearVelocity (given in the reference
// space), or null when the browser does not report one.
export function xrVelocity(origin: Pose, grip: XrPoseLike): [number, number, number] | null {
  const v = grip.linearVelocity;
  if (!v) return null;
  return rotate(origin.q, [v.x, v.y, v.z]);
}

// One eye's T_eye from its XRView.transform (the eye's pose in the reference space).
export function xrEyeTransform(origin: Pose, viewTransform: XrRigid): Mat4 {
  return eyeTransform(compose(origin, fromXr(viewTransform)));
}

// XRView.projectionMatrix (column-major Float32Array) as our row-major T_can.
export function xrProjection(m: ArrayLike<number>): Mat4 {
  if (m.length !== 16) throw new Error(`XRView.projectionMatrix has ${m.length} entries, not 16`);
  const out = new Array(16);
  for (let i = 0; i < 4; ++i) for (let j = 0; j < 4; ++j) out[4 * i + j] = m[4 * j + i];
  return out;
}

// A finite-difference velocity over the last `window` seconds of timestamped positions, for a
// browser that gives no linearVelocity (and for the desktop hand).
export class VelocityTracker {
  private samples: Array<{ t: number; p: readonly number[] }> = [];
  constructor(private readonly window = 0.1) {}
  add(tSeconds: number, p: readonly number[]) {
    const last = this.samples[this.samples.length - 1];
    if (last && tSeconds <= last.t) return;
    this.samples.push({ t: tSeconds, p: [...p] });
    while (this.samples.length > 2 && tSeconds - this.samples[0].t > this.window) this.samples.shift();
  }
  // At time `now` (seconds, the samples' clock): zero when nothing came for the window (frames
  // that stalled while the hand stood still must not throw with the speed from before).
  velocity(now?: number): [number, number, number] {
    if (this.samples.length < 2) return [0, 0, 0];
    const a = this.samples[0], b = this.samples[this.samples.length - 1];
    if (now !== undefined && now - b.t > this.window) return [0, 0, 0];
    if (b.t - a.t < 0.005) return [0, 0, 0];
    // Least squares p = p0 + v t over the window, as the server's own estimate: the two ends
    // alone swung by half again with a few uneven frames (a 2 m/s swing thrown at 1.2 to 3.7).
    const n = this.samples.length;
    let st = 0, stt = 0;
    const sp = [0, 0, 0], stp = [0, 0, 0];
    for (const s of this.samples) {
      const t = s.t - a.t;
      st += t;
      stt += t * t;
      for (let i = 0; i < 3; ++i) {
        sp[i] += s.p[i];
        stp[i] += t * s.p[i];
      }
    }
    const den = n * stt - st * st;
    if (!(den > 0)) return [0, 0, 0];
    return [0, 1, 2].map((i) => (n * stp[i] - st * sp[i]) / den) as [number, number, number];
  }
}
