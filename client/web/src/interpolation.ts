// The jitter buffer, as client/include/vw/client/interpolation.hpp describes the C++ one: complete
// snapshot ticks in (server time), the pose of every entity at the render time out: between the
// two samples that bracket it, slerp on the shorter arc and linear position; after the newest,
// held (no extrapolation here). An entity absent from a tick has not changed since the previous.
import type { Pose } from "./codec.js";

interface Sample {
  t: number; // server time, microseconds
  pose: Pose;
}

export function slerp(a: number[], b: number[], t: number): [number, number, number, number] {
  let dot = a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3];
  const bb = dot < 0 ? b.map((x) => -x) : b.slice(); // q ~ -q: the shorter arc
  dot = Math.abs(dot);
  let wa: number, wb: number;
  if (dot > 0.9995) {
    wa = 1 - t;
    wb = t;
  } else {
    const th = Math.acos(Math.min(1, dot));
    wa = Math.sin((1 - t) * th) / Math.sin(th);
    wb = Math.sin(t * th) / Math.sin(th);
  }
  const q = [0, 1, 2, 3].map((i) => wa * a[i] + wb * bb[i]);
  const n = Math.hypot(q[0], q[1], q[2], q[3]);
  return [q[0] / n, q[1] / n, q[2] / n, q[3] / n];
}

export function interpolate(a: Pose, b: Pose, t: number): Pose {
  return {
    q: slerp(a.q, b.q, t),
    p: [a.p[0] + t * (b.p[0] - a.p[0]), a.p[1] + t * (b.p[1] - a.p[1]), a.p[2] + t * (b.p[2] - a.p[2])],
  };
}

export class InterpolationBuffer {
  private samples = new Map<number, Sample[]>();
  private newestTick = 0;
  private newestTime = -Infinity;
  constructor(private readonly maxSamples = 32) {}

  // One complete tick: the entities whose pose changed (or all). Older or repeated: ignored.
  push(tick: number, serverTimeUs: number, changed: Iterable<[number, Pose]>): boolean {
    if (tick <= this.newestTick || serverTimeUs <= this.newestTime) return false;
    this.newestTick = tick;
    this.newestTime = serverTimeUs;
    for (const [e, pose] of changed) {
      let list = this.samples.get(e);
      if (!list) this.samples.set(e, (list = []));
      list.push({ t: serverTimeUs, pose });
      if (list.length > this.maxSamples) list.splice(0, list.length - this.maxSamples);
    }
    return true;
  }

  remove(entity: number): void {
    this.samples.delete(entity);
  }

  newestServerTime(): number {
    return this.newestTime;
  }

  // The pose at server time t, or undefined for an entity never sampled.
  sample(entity: number, t: number): Pose | undefined {
    const list = this.samples.get(entity);
    if (!list || list.length === 0) return undefined;
    if (t <= list[0].t) return list[0].pose;
    const last = list[list.length - 1];
    if (t >= last.t) return last.pose;
    const hi = list.findIndex((s) => s.t > t);
    const a = list[hi - 1], b = list[hi];
    return interpolate(a.pose, b.pose, (t - a.t) / (b.t - a.t));
  }

  entities(): IterableIterator<number> {
    return this.samples.keys();
  }
}
