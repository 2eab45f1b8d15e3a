// WebXR without a headset: the XR-pose -> Input mapping, and each eye's matrices from an XRView
// (T_eye from XRView.transform, T_can from XRView.projectionMatrix) against `vwclient matrices`
// on the same head pose, IPD and asymmetric field of view: the views are made as a browser makes
// them (each eye's pose the head's moved by -+ipd/2 along its x axis, in the reference space;
// the projection the OpenGL frustum of the eye's field-of-view tangents, column-major), the
// reference space placed in the world by a random origin (yaw and floor point).
import { test } from "node:test";
import assert from "node:assert/strict";
import { execFileSync } from "node:child_process";
import * as V from "./dist/lib.mjs";
import { close, rng, rows } from "./matrices.mjs";

const vwclient = process.env.VWCLIENT;
const f = Math.fround;
const rigid = (pose) => ({ position: { x: pose.p[0], y: pose.p[1], z: pose.p[2] },
                           orientation: { w: pose.q[0], x: pose.q[1], y: pose.q[2], z: pose.q[3] } });
const closeV = (a, b, what, tol = 1e-9) =>
  a.forEach((x, i) => assert.ok(Math.abs(x - b[i]) <= tol, `${what}[${i}]: ${x} vs ${b[i]}`));
const sameRotation = (qa, qb, what, tol = 1e-9) => {
  const dot = Math.abs(qa.reduce((s, x, i) => s + x * qb[i], 0));
  assert.ok(Math.abs(dot - 1) <= tol, `${what}: |q_a . q_b| = ${dot}`);
};

// The OpenGL frustum of four tangents (left, down negative), as browsers fill projectionMatrix.
function glProjection(tl, tr, tu, td, n, fa) {
  const l = tl * n, r = tr * n, t = tu * n, b = td * n;
  const rowMajor = [2 * n / (r - l), 0, (r + l) / (r - l), 0,
                    0, 2 * n / (t - b), (t + b) / (t - b), 0,
                    0, 0, -(fa + n) / (fa - n), -2 * fa * n / (fa - n),
                    0, 0, -1, 0];
  return Float32Array.from(V.toColumnMajor(rowMajor));
}

test("each eye's matrices from XRView equal vwclient's left and right chains", { skip: !vwclient && "VWCLIENT unset (run through ctest)" }, () => {
  const r = rng(2024);
  for (let k = 0; k < 20; ++k) {
    const q = [r() * 2 - 1, r() * 2 - 1, r() * 2 - 1, r() * 2 - 1].map((x) => +x.toPrecision(8));
    const p = [r() * 20 - 10, r() * 2 + 0.5, r() * 20 - 10].map((x) => +x.toPrecision(8));
    const near = +(0.05 + r() * 0.2).toPrecision(6), far = +(near + 10 + r() * 500).toPrecision(6);
    const ipd = +(0.055 + r() * 0.02).toPrecision(6);
    // A headset's per-eye field of view: the outer side wider (asymmetric), in degrees.
    const fov = [-(40 + r() * 15), 35 + r() * 15, 35 + r() * 15, -(40 + r() * 15)].map((x) => +x.toPrecision(6));
    const args = ["matrices", "--pose", [...q, ...p].join(","), "--near", `${near}`, "--far", `${far}`,
                  "--width", "1832", "--height", "1920", "--ipd", `${ipd}`, "--convention", "opengl", "--fov", fov.join(",")];
    const want = JSON.parse(execFileSync(vwclient, args, { encoding: "utf8" }));
    const what = `case ${k} (${vwclient} ${args.join(" ")})`;
    const qf = q.map(f), n = Math.hypot(...qf);
    const head = { q: qf.map((x) => x / n), p: p.map(f) };
    const origin = V.xrOrigin({ q: [1, 0, 0, 0], p: [r() * 10 - 5, 0, r() * 10 - 5] }, r() * 2 * Math.PI);
    const headXr = V.compose(V.inverse(origin), head); // what the viewer pose reads
    const eyeView = (side) => rigid(V.compose(headXr, { q: [1, 0, 0, 0], p: [side * f(ipd) / 2, 0, 0] }));
    const rad = (d) => f(f(d) * f(Math.PI / 180));
    const [tl, tr, tu, td] = fov.map((d) => Math.tan(rad(d)));
    const proj = V.xrProjection(glProjection(tl, tr, tu, td, f(near), f(far)));
    const bound = V.mul([1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 0, 0, 0, 1], V.translation(...head.p.map(Math.abs)));
    close(rows(V.xrEyeTransform(origin, eyeView(-1))), rows(V.mul(want.left.flat(), want.eye.flat())), `${what} left T_eye`, bound);
    close(rows(V.xrEyeTransform(origin, eyeView(1))), rows(V.mul(want.right.flat(), want.eye.flat())), `${what} right T_eye`, bound);
    close(rows(proj), want.canonical, `${what} T_can`, undefined, 1e-5);
  }
});

test("head and controllers map to the Input's world poses; a lost controller keeps its rest pose", () => {
  // The player stood at (2, 1.7, 5) facing +x (yaw -90 degrees): the reference space's -z is +x.
  const origin = V.xrOrigin({ q: [1, 0, 0, 0], p: [2, 1.7, 5] }, -Math.PI / 2);
  closeV(origin.p, [2, 0, 5], "origin on the floor");
  const viewer = { transform: rigid({ q: [1, 0, 0, 0], p: [0, 1.6, 0] }) };
  const right = { transform: rigid({ q: [Math.SQRT1_2, Math.SQRT1_2, 0, 0], p: [0.2, 1.2, -0.4] }),
                  linearVelocity: { x: 0, y: 0, z: -2 } };
  const restLeft = { q: [1, 0, 0, 0], p: [9, 9, 9] };
  const inp = V.xrInputs(origin, viewer, { left: null, right }, { left: restLeft, right: restLeft });
  closeV(inp.head.p, [2, 1.6, 5], "head");
  // Forward (-z in the reference space) is +x in the world.
  closeV(V.rotate(inp.head.q, [0, 0, -1]), [1, 0, 0], "head forward");
  // The controller 0.4 m ahead and 0.2 m right: (2.4, 1.2, 5.2) in the world.
  closeV(inp.right.p, [2.4, 1.2, 5.2], "right hand");
  sameRotation(inp.right.q, V.qmul(origin.q, [Math.SQRT1_2, Math.SQRT1_2, 0, 0]), "right hand rotation");
  assert.equal(inp.left, restLeft);
  // Its velocity, forward in the reference space, is +x in the world.
  closeV(V.xrVelocity(origin, right), [2, 0, 0], "throw velocity");
  assert.equal(V.xrVelocity(origin, { transform: right.transform }), null);
});

test("compose and inverse agree with the matrices on random poses", () => {
  const r = rng(7);
  const randomPose = () => {
    const q = [r() - 0.5, r() - 0.5, r() - 0.5, r() - 0.5];
    const n = Math.hypot(...q);
    return { q: q.map((x) => x / n), p: [r() * 10 - 5, r() * 10 - 5, r() * 10 - 5] };
  };
  for (let k = 0; k < 50; ++k) {
    const a = randomPose(), b = randomPose();
    const want = V.mul(V.poseMatrix(a), V.poseMatrix(b));
    const got = V.poseMatrix(V.compose(a, b));
    got.forEach((x, i) => assert.ok(Math.abs(x - want[i]) < 1e-12 * 10, `compose entry ${i}: ${x} vs ${want[i]}`));
    const id = V.poseMatrix(V.compose(a, V.inverse(a)));
    [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1].forEach((x, i) => assert.ok(Math.abs(id[i] - x) < 1e-12, `a a^-1 entry ${i}`));
  }
});

test("the velocity tracker reads timestamps, not arrival", () => {
  const t = new V.VelocityTracker(0.1);
  assert.deepEqual(t.velocity(), [0, 0, 0]);
  // Frames at uneven times (8, 25, 3, 31 ms apart) of a hand at 1.5 m/s in x.
  let time = 0;
  for (const dt of [0.008, 0.025, 0.003, 0.031, 0.011, 0.016]) {
    time += dt;
    t.add(time, [1.5 * time, 1, 0]);
  }
  closeV(t.velocity(), [1.5, 0, 0], "velocity", 1e-9);
  t.add(time, [100, 0, 0]); // a repeated timestamp is ignored
  closeV(t.velocity(), [1.5, 0, 0], "after a repeat", 1e-9);
  closeV(t.velocity(time + 0.05), [1.5, 0, 0], "50 ms later", 1e-9);
  closeV(t.velocity(time + 0.2), [0, 0, 0], "nothing for 200 ms: stalled, not moving", 0);
  // A 2 m/s swing sampled at uneven frames whose positions lag by up to 10 ms (an input device
  // polled apart from the frames): the fit over the window stays near 2 m/s.
  const swing = new V.VelocityTracker(0.1);
  let ts = 0, seed = 7;
  const rnd = () => ((seed = (seed * 1103515245 + 12345) % 2147483648) / 2147483648);
  for (let i = 0; i < 12; ++i) {
    ts += 0.01 + 0.04 * rnd();
    const lag = 0.01 * rnd();
    swing.add(ts, [0, 0, 2 * (ts - lag)]);
  }
  const v = swing.velocity(ts);
  assert.ok(Math.abs(v[2] - 2) < 0.3, `a jittered 2 m/s swing: ${v[2].toFixed(3)} m/s`);
});
