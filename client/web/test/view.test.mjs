// The web client's matrices against `vwclient matrices` on random poses, fields of view, sizes,
// IPDs and conventions: every entry of T_eye, T_can, T_vp, T_left, T_right and the three chains
// within 1e-6 (matrices.mjs: relative to the entry's magnitude bound, as vwclient is float).
import { test } from "node:test";
import assert from "node:assert/strict";
import { execFileSync } from "node:child_process";
import * as V from "./dist/lib.mjs";
import { abs, close, rng, rows } from "./matrices.mjs";

const vwclient = process.env.VWCLIENT;
const f = Math.fround;

test("matrices equal vwclient's on 40 random inputs", { skip: !vwclient && "VWCLIENT unset (run through ctest)" }, () => {
  const r = rng(12345);
  for (let k = 0; k < 40; ++k) {
    const q = [r() * 2 - 1, r() * 2 - 1, r() * 2 - 1, r() * 2 - 1].map((x) => +x.toPrecision(8));
    const p = [r() * 20 - 10, r() * 3, r() * 20 - 10].map((x) => +x.toPrecision(8));
    const width = 64 + Math.floor(r() * 1900), height = 64 + Math.floor(r() * 1000);
    const near = +(0.01 + r() * 0.5).toPrecision(6), far = +(near + 1 + r() * 500).toPrecision(6);
    const ipd = +(r() * 0.08).toPrecision(6);
    const convention = ["book", "opengl", "vulkan"][k % 3];
    const symmetric = k % 2 === 0;
    const fovY = +(20 + r() * 100).toPrecision(6);
    const fov = [-(10 + r() * 50), 10 + r() * 50, 10 + r() * 50, -(10 + r() * 50)].map((x) => +x.toPrecision(6));
    const args = ["matrices", "--pose", [...q, ...p].join(","), "--near", `${near}`, "--far", `${far}`,
                  "--width", `${width}`, "--height", `${height}`, "--ipd", `${ipd}`, "--convention", convention,
                  ...(symmetric ? ["--fov-y", `${fovY}`] : ["--fov", fov.join(",")])];
    const want = JSON.parse(execFileSync(vwclient, args, { encoding: "utf8" }));
    // The pose as vwclient reads it: floats, normalised.
    const qf = q.map(f), n = Math.hypot(...qf);
    const pose = { q: qf.map((x) => x / n), p: p.map(f) };
    const rad = (d) => f(f(d) * f(Math.PI / 180));
    const fr = symmetric
      ? V.symmetricFrustum(rad(fovY), f(width) / f(height), f(near), f(far))
      : V.asymmetricFrustum(...fov.map(rad), f(near), f(far));
    const v = V.viewChain(pose, fr, width, height, f(ipd), convention);
    const what = `case ${k} (${vwclient} ${args.join(" ")})`;
    // |T_eye| as [1 | 0] [I | |e|] (a float rotation's entries carry absolute, not relative,
    // rounding), and the chains over absolute values.
    const eyeBound = V.mul([1, 1, 1, 0, 1, 1, 1, 0, 1, 1, 1, 0, 0, 0, 0, 1], abs(V.translation(...pose.p)));
    const canBound = V.mul(abs(v.viewport), abs(v.canonical));
    close(rows(v.eye), want.eye, `${what} eye`, eyeBound);
    close(rows(v.canonical), want.canonical, `${what} canonical`);
    close(rows(v.viewport), want.viewport, `${what} viewport`);
    close(rows(v.left), want.left, `${what} left`);
    close(rows(v.right), want.right, `${what} right`);
    close(rows(V.cyclopeanChain(v)), want.chain.cyclopean, `${what} chain`, V.mul(canBound, eyeBound));
    close(rows(V.leftChain(v)), want.chain.left, `${what} left chain`,
          V.mul(canBound, V.mul(abs(v.left), eyeBound)));
    close(rows(V.rightChain(v)), want.chain.right, `${what} right chain`,
          V.mul(canBound, V.mul(abs(v.right), eyeBound)));
  }
});

test("the chain puts the look-at target at the image centre", () => {
  // Eye at (0, 1.6, 3) looking at (0, 1, 0): yaw 0, pitch atan2(-0.6, 3).
  const head = { q: V.yawPitch(0, Math.atan2(-0.6, 3)), p: [0, 1.6, 3] };
  const fr = V.symmetricFrustum((70 * Math.PI) / 180, 640 / 360, 0.05, 200);
  const [x, y] = V.pixelOf(head, fr, 640, 360, [0, 1, 0]);
  assert.ok(Math.abs(x - 319.5) < 1e-6 && Math.abs(y - 179.5) < 1e-6, `${x}, ${y}`);
  // A point below the view axis lands in the lower half of the image (rows count from the top).
  assert.ok(V.pixelOf(head, fr, 640, 360, [0, 0, 0])[1] > 180);
});
