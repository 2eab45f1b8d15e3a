// What the matrix tests share: a seeded generator, rows of a row-major 4x4, and the comparison
// with vwclient's matrices: within tol (1e-6) of vwclient's entry, relative to the entry's
// magnitude bound when that exceeds 1 (vwclient computes in float, so an entry that is a sum of
// large cancelling terms carries float rounding of those terms; the bound is the same product
// over |entries|).
import assert from "node:assert/strict";

export function rng(seed) {
  let s = seed >>> 0;
  return () => ((s = (Math.imul(s, 1664525) + 1013904223) >>> 0) / 2 ** 32);
}
export const rows = (m) => [0, 1, 2, 3].map((i) => m.slice(4 * i, 4 * i + 4));
export const abs = (m) => m.map(Math.abs);
export function close(got, want, what, bound, tol = 1e-6) {
  for (let i = 0; i < 4; ++i) {
    for (let j = 0; j < 4; ++j) {
      const a = got[i][j], b = want[i][j];
      const scale = Math.max(1, Math.abs(b), bound ? bound[4 * i + j] : 0);
      assert.ok(Math.abs(a - b) <= tol * scale, `${what}[${i}][${j}]: ${a} vs vwclient ${b}`);
    }
  }
}
