// The client's own matrices: the book's chain T_vp T_can T_eye (LaValle 3.41, 3.51) from a head
// pose and a display, as sim/src/geometry/viewing.cpp builds them. Matrices are row-major arrays
// of 16 numbers acting on column vectors; toThree() hands them to three.js (column-major).
import type { Pose } from "./codec.js";

export type Mat4 = number[]; // 16, row-major
export type Convention = "book" | "opengl" | "vulkan";

export interface Frustum {
  l: number;
  r: number;
  b: number;
  t: number;
  n: number; // negative z, as in the book
  f: number;
}

export const kDefaultIpd = 0.064;

export function mul(a: Mat4, b: Mat4): Mat4 {
  const out = new Array(16).fill(0);
  for (let i = 0; i < 4; ++i)
    for (let j = 0; j < 4; ++j) {
      let s = 0;
      for (let k = 0; k < 4; ++k) s += a[4 * i + k] * b[4 * k + j];
      out[4 * i + j] = s;
    }
  return out;
}

export function apply(m: Mat4, p: [number, number, number]): [number, number, number, number] {
  const v = [p[0], p[1], p[2], 1];
  const o = [0, 0, 0, 0];
  for (let i = 0; i < 4; ++i) o[i] = m[4 * i] * v[0] + m[4 * i + 1] * v[1] + m[4 * i + 2] * v[2] + m[4 * i + 3] * v[3];
  return o as [number, number, number, number];
}

export function translation(x: number, y: number, z: number): Mat4 {
  return [1, 0, 0, x, 0, 1, 0, y, 0, 0, 1, z, 0, 0, 0, 1];
}

// R(q) for q = (a, b, c, d) unit: (3.33) of the book, its diagonal written 1 - 2(..) as GLM does.
export function rotation(q: [number, number, number, number]): number[] {
  const [a, b, c, d] = q;
  return [
    1 - 2 * (c * c + d * d), 2 * (b * c - a * d), 2 * (b * d + a * c),
    2 * (b * c + a * d), 1 - 2 * (b * b + d * d), 2 * (c * d - a * b),
    2 * (b * d - a * c), 2 * (c * d + a * b), 1 - 2 * (b * b + c * c),
  ];
}

// T_rb: rotate by q, then translate by p.
export function poseMatrix(pose: Pose): Mat4 {
  const r = rotation(pose.q);
  return [r[0], r[1], r[2], pose.p[0], r[3], r[4], r[5], pose.p[1], r[6], r[7], r[8], pose.p[2], 0, 0, 0, 1];
}

// (3.36): T_eye = [R_eye^T | 0] [I | -e], the inverse of the eye's pose.
export function eyeTransform(pose: Pose): Mat4 {
  const r = rotation(pose.q);
  const e = pose.p;
  const rt = [r[0], r[3], r[6], r[1], r[4], r[7], r[2], r[5], r[8]];
  const tx = -(rt[0] * e[0] + rt[1] * e[1] + rt[2] * e[2]);
  const ty = -(rt[3] * e[0] + rt[4] * e[1] + rt[5] * e[2]);
  const tz = -(rt[6] * e[0] + rt[7] * e[1] + rt[8] * e[2]);
  return [rt[0], rt[1], rt[2], tx, rt[3], rt[4], rt[5], ty, rt[6], rt[7], rt[8], tz, 0, 0, 0, 1];
}

export function symmetricFrustum(fovY: number, aspect: number, near: number, far: number): Frustum {
  if (!(fovY > 0 && fovY < Math.PI)) throw new Error("vertical field of view must be between 0 and 180 degrees");
  if (!(aspect > 0)) throw new Error("aspect ratio must be positive");
  if (!(near > 0) || !(far > near)) throw new Error("need 0 < near < far");
  const t = fround(near * Math.tan(fround(0.5 * fovY)));
  const r = fround(t * aspect);
  return { l: -r, r, b: -t, t, n: -near, f: -far };
}

// OpenXR angles (left, right, up, down; left and down negative), as WebXR's views give them.
export function asymmetricFrustum(left: number, right: number, up: number, down: number,
                                  near: number, far: number): Frustum {
  if (!(left < right) || !(down < up)) throw new Error("field of view: need left < right and down < up");
  if (!(near > 0) || !(far > near)) throw new Error("need 0 < near < far");
  return { l: near * Math.tan(left), r: near * Math.tan(right), b: near * Math.tan(down),
           t: near * Math.tan(up), n: -near, f: -far };
}
const fround = Math.fround;

// (3.45), (3.47), (3.48): near plane -> depth +1, far plane -> -1 after division.
export function canonicalBook(fr: Frustum): Mat4 {
  const { l, r, b, t, n, f } = fr;
  const tp = [n, 0, 0, 0, 0, n, 0, 0, 0, 0, n + f, -f * n, 0, 0, 1, 0];
  const tst = [2 / (r - l), 0, 0, -(r + l) / (r - l), 0, 2 / (t - b), 0, -(t + b) / (t - b),
               0, 0, 2 / (n - f), -(n + f) / (n - f), 0, 0, 0, 1];
  return mul(tst, tp);
}

// OpenGL (near -> -1, far -> +1: what three.js's WebGL renderer expects) or Vulkan (0..1).
export function canonical(fr: Frustum, c: Convention): Mat4 {
  if (c === "book") return canonicalBook(fr);
  const { l, r, b, t } = fr;
  const nd = -fr.n, fd = -fr.f;
  const zs = c === "opengl" ? -(fd + nd) / (fd - nd) : -fd / (fd - nd);
  const zt = c === "opengl" ? (-2 * fd * nd) / (fd - nd) : (-fd * nd) / (fd - nd);
  return [(2 * nd) / (r - l), 0, (r + l) / (r - l), 0, 0, (2 * nd) / (t - b), (t + b) / (t - b), 0,
          0, 0, zs, zt, 0, 0, -1, 0];
}

// (3.49) for the book: pixel (0, 0) at the lower left, centres on integers.
export function viewport(width: number, height: number, c: Convention): Mat4 {
  const m = width, n = height;
  if (c === "book") return [m / 2, 0, 0, (m - 1) / 2, 0, n / 2, 0, (n - 1) / 2, 0, 0, 1, 0, 0, 0, 0, 1];
  if (c === "opengl") return [m / 2, 0, 0, m / 2, 0, n / 2, 0, n / 2, 0, 0, 0.5, 0.5, 0, 0, 0, 1];
  return [m / 2, 0, 0, m / 2, 0, -n / 2, 0, n / 2, 0, 0, 1, 0, 0, 0, 0, 1];
}

export interface ViewChain {
  eye: Mat4;
  canonical: Mat4;
  viewport: Mat4;
  left: Mat4; // (3.50)
  right: Mat4; // (3.52)
}

export function viewChain(head: Pose, fr: Frustum, width: number, height: number,
                          ipd = kDefaultIpd, c: Convention = "book"): ViewChain {
  return {
    eye: eyeTransform(head),
    canonical: canonical(fr, c),
    viewport: viewport(width, height, c),
    left: translation(0.5 * ipd, 0, 0),
    right: translation(-0.5 * ipd, 0, 0),
  };
}

export function cyclopeanChain(v: ViewChain): Mat4 {
  return mul(v.viewport, mul(v.canonical, v.eye));
}
export function leftChain(v: ViewChain): Mat4 {
  return mul(v.viewport, mul(v.canonical, mul(v.left, v.eye)));
}
export function rightChain(v: ViewChain): Mat4 {
  return mul(v.viewport, mul(v.canonical, mul(v.right, v.eye)));
}

// The pixel (x right, y down from the top row, as a screenshot counts) where a world point lands.
export function pixelOf(head: Pose, fr: Frustum, width: number, height: number,
                        p: [number, number, number]): [number, number] {
  const v = viewChain(head, fr, width, height, 0, "book");
  const h = apply(cyclopeanChain(v), p);
  return [h[0] / h[3], height - 1 - h[1] / h[3]];
}

// A yaw (about y) then pitch (about x) head orientation: R = R_y(yaw) R_x(pitch) (3.19).
export function yawPitch(yaw: number, pitch: number): [number, number, number, number] {
  const cy = Math.cos(yaw / 2), sy = Math.sin(yaw / 2), cp = Math.cos(pitch / 2), sp = Math.sin(pitch / 2);
  // q_y * q_x with q_y = (cy, 0, sy, 0), q_x = (cp, sp, 0, 0)
  return [cy * cp, cy * sp, sy * cp, -sy * sp];
}

// Row-major to three.js's column-major elements.
export function toColumnMajor(m: Mat4): number[] {
  const out = new Array(16);
  for (let i = 0; i < 4; ++i) for (let j = 0; j < 4; ++j) out[4 * j + i] = m[4 * i + j];
  return out;
}
