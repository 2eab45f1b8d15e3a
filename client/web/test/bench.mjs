// The web client's snapshot cost with 1,000 bodies (reported, not asserted): the C++ encoder's
// session (vw_web_vectors SEED quantised 1000: a full tick, then 11 deltas against acknowledged
// ticks) replayed through what Session.onSnapshot does per tick: SnapshotReceiver.apply on each
// part, ChangedPoses.take (dequantise of what changed), InterpolationBuffer.push, and one
// render-time sample of every body (what drawWorld asks per frame). Node, no browser: the figure
// is the JavaScript cost alone; `node bench.mjs [REPEATS]` (the vw_web_bench target runs it).
import { execFileSync } from "node:child_process";
import { ChangedPoses, InterpolationBuffer, SnapshotReceiver } from "./dist/lib.mjs";

const tool = process.env.VW_WEB_VECTORS;
if (!tool) {
  console.error("bench.mjs: set VW_WEB_VECTORS to the vw_web_vectors binary (the vw_web_bench target does)");
  process.exit(2);
}
const bodies = 1000, repeats = Number(process.argv[2] ?? 200);
const v = JSON.parse(execFileSync(tool, ["7", "quantised", `${bodies}`], { encoding: "utf8", maxBuffer: 256 << 20 }));
const f = Math.fround;
const cfg = {
  worldMin: v.codec.world_min.map(f), positionStep: f(v.codec.position_step),
  positionBits: v.codec.position_bits, rotationBits: v.codec.rotation_bits, exact: v.codec.exact,
};
const fromHex = (s) => Uint8Array.from({ length: s.length / 2 }, (_, i) => parseInt(s.substr(2 * i, 2), 16));
const ticks = v.ticks.map((t) => t.parts.map((p) => ({
  tick: p.tick, baselineTick: p.baseline_tick, serverTimeUs: p.server_time_us, part: p.part, partCount: p.part_count,
  bodyCount: p.body_count, data: fromHex(p.data), removed: new Uint32Array(0),
})));
const bytes = (t) => t.reduce((s, p) => s + p.data.length, 0);

const cost = { full: [], delta: [], sample: [] };
let sink = 0;
for (let r = 0; r < repeats; ++r) {
  const receiver = new SnapshotReceiver(cfg);
  const buffer = new InterpolationBuffer();
  const changed = new ChangedPoses();
  for (const parts of ticks) {
    const t0 = performance.now();
    let done = false;
    for (const p of parts) done = receiver.apply(p).status === "completed";
    if (!done) throw new Error(`tick ${parts[0].tick} did not complete`);
    const poses = changed.take(cfg, receiver.state(parts[0].tick), []);
    buffer.push(parts[0].tick, parts[0].serverTimeUs, poses);
    const t1 = performance.now();
    for (const e of buffer.entities()) sink += buffer.sample(e, parts[0].serverTimeUs - 8000)?.p[0] ?? 0;
    const t2 = performance.now();
    (parts[0].baselineTick === 0 ? cost.full : cost.delta).push(t1 - t0);
    cost.sample.push(t2 - t1);
  }
}
const median = (a) => [...a].sort((x, y) => x - y)[Math.floor(a.length / 2)];
const p95 = (a) => [...a].sort((x, y) => x - y)[Math.floor(a.length * 0.95)];
console.log(`web client snapshot cost, ${bodies} bodies, ${repeats} replays of ${ticks.length} ticks (node ${process.version}):`);
console.log(`  full tick  (${bytes(ticks[0])} B, ${ticks[0].length} parts): median ${(1000 * median(cost.full)).toFixed(0)} us, p95 ${(1000 * p95(cost.full)).toFixed(0)} us`);
console.log(`  delta tick (${bytes(ticks[1])} B, ${ticks[1].length} parts): median ${(1000 * median(cost.delta)).toFixed(0)} us, p95 ${(1000 * p95(cost.delta)).toFixed(0)} us`);
console.log(`  sampling every body once (a frame's drawWorld): median ${(1000 * median(cost.sample)).toFixed(0)} us`);
if (Number.isNaN(sink)) console.log(""); // keeps the samples alive
