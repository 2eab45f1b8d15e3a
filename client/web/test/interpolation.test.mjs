// The jitter buffer: bracketing samples interpolate (slerp on the shorter arc, linear position),
// before the first and after the newest the pose is held, older ticks are ignored.
import { test } from "node:test";
import assert from "node:assert/strict";
import { InterpolationBuffer, slerp } from "./dist/lib.mjs";

const near = (a, b, eps = 1e-9) => a.every((x, i) => Math.abs(x - b[i]) < eps);

test("interpolates between the samples that bracket the render time", () => {
  const b = new InterpolationBuffer();
  const half = Math.SQRT1_2;
  assert.ok(b.push(1, 1000, [[7, { q: [1, 0, 0, 0], p: [0, 0, 0] }]]));
  assert.ok(b.push(2, 2000, [[7, { q: [half, 0, half, 0], p: [2, 0, -4] }]]));
  const mid = b.sample(7, 1500);
  assert.ok(near(mid.p, [1, 0, -2]));
  // Half of a quarter turn about y: an eighth.
  assert.ok(near(mid.q, [Math.cos(Math.PI / 8), 0, Math.sin(Math.PI / 8), 0]));
  assert.ok(near(b.sample(7, 500).p, [0, 0, 0]), "held before the first sample");
  assert.ok(near(b.sample(7, 9000).p, [2, 0, -4]), "held after the newest");
  assert.equal(b.push(2, 2500, []), false, "a repeated tick is ignored");
  assert.equal(b.push(3, 1900, []), false, "an older server time is ignored");
  assert.equal(b.sample(8, 1500), undefined);
  b.remove(7);
  assert.equal(b.sample(7, 1500), undefined);
});

test("slerp takes the shorter arc (q and -q are one rotation)", () => {
  const a = [1, 0, 0, 0];
  const b = [-Math.cos(0.1), 0, -Math.sin(0.1), 0]; // a 0.2 rad turn, written as -q
  const m = slerp(a, b, 0.5);
  const sign = Math.sign(m[0]);
  assert.ok(near(m.map((x) => x * sign), [Math.cos(0.05), 0, Math.sin(0.05), 0]));
});
