// The web client's decoder against the C++ encoder: vw_web_vectors encodes 12 ticks of 300 random
// bodies (full, then deltas against acknowledged ticks); every pose the web client decodes must
// equal, as float32, what the C++ SnapshotReceiver decodes.
import { test } from "node:test";
import assert from "node:assert/strict";
import { execFileSync } from "node:child_process";
import { ChangedPoses, SnapshotReceiver, dequantise } from "./dist/lib.mjs";

const tool = process.env.VW_WEB_VECTORS;

function run(args) {
  return JSON.parse(execFileSync(tool, args, { encoding: "utf8", maxBuffer: 64 << 20 }));
}

function fromHex(s) {
  const out = new Uint8Array(s.length / 2);
  for (let i = 0; i < out.length; ++i) out[i] = parseInt(s.substr(2 * i, 2), 16);
  return out;
}

for (const args of [["1"], ["2"], ["3", "exact"]]) {
  test(`decodes the C++ encoder's snapshots (seed ${args.join(" ")})`, { skip: !tool && "VW_WEB_VECTORS unset (run through ctest)" }, () => {
    const v = run(args);
    const f = Math.fround;
    const cfg = {
      worldMin: v.codec.world_min.map(f), positionStep: f(v.codec.position_step),
      positionBits: v.codec.position_bits, rotationBits: v.codec.rotation_bits, exact: v.codec.exact,
    };
    const receiver = new SnapshotReceiver(cfg);
    let deltas = 0, compared = 0;
    for (const t of v.ticks) {
      let status = "";
      for (const p of t.parts) {
        if (p.baseline_tick !== 0) ++deltas;
        status = receiver.apply({
          tick: p.tick, baselineTick: p.baseline_tick, serverTimeUs: p.server_time_us, part: p.part,
          partCount: p.part_count, bodyCount: p.body_count, data: fromHex(p.data), removed: new Uint32Array(0),
        }).status;
      }
      assert.equal(status, "completed", `tick ${t.tick}`);
      const state = receiver.state(t.tick);
      for (const [e, qa, qb, qc, qd, px, py, pz] of t.poses) {
        const got = dequantise(cfg, state.get(e));
        assert.deepEqual([...got.q, ...got.p], [qa, qb, qc, qd, px, py, pz].map(f), `tick ${t.tick} entity ${e}`);
        ++compared;
      }
    }
    assert.ok(deltas > 0, "the vectors must include delta parts");
    assert.ok(compared >= 12 * 300, `compared ${compared} poses`);
  });
}

test("a corrupted part is refused, not misread", { skip: !tool && "VW_WEB_VECTORS unset" }, () => {
  const v = run(["4"]);
  const cfg = { worldMin: v.codec.world_min.map(Math.fround), positionStep: Math.fround(v.codec.position_step),
                positionBits: v.codec.position_bits, rotationBits: v.codec.rotation_bits, exact: false };
  const p = v.ticks[0].parts[0];
  const data = fromHex(p.data);
  const receiver = new SnapshotReceiver(cfg);
  // One record too many announced: the decoder runs out of bits.
  assert.throws(() => receiver.apply({ tick: p.tick, baselineTick: 0, serverTimeUs: 0, part: 0, partCount: p.part_count,
                                       bodyCount: p.body_count + 1, data, removed: new Uint32Array(0) }));
  // A trailing byte after the records.
  const padded = new Uint8Array(data.length + 1);
  padded.set(data);
  assert.throws(() => new SnapshotReceiver(cfg).apply({ tick: p.tick, baselineTick: 0, serverTimeUs: 0, part: 0,
    partCount: p.part_count, bodyCount: p.body_count, data: padded, removed: new Uint32Array(0) }));
});

// Welcome.snapshot_as_of: a body deferred while a newer, unacknowledged tick's pose of it was
// shown keeps that pose (no step back), one back at its baseline pose is told by
// Snapshot.repeated; without the switch, today's behaviour (the C++ receiver's, either way).
for (const asOf of [true, false]) {
  test(`as-of snapshots (snapshot_as_of ${asOf})`, { skip: !tool && "VW_WEB_VECTORS unset" }, () => {
    const v = run(["asof"]);
    const f = Math.fround;
    const cfg = {
      worldMin: v.codec.world_min.map(f), positionStep: f(v.codec.position_step),
      positionBits: v.codec.position_bits, rotationBits: v.codec.rotation_bits, exact: false,
    };
    const receiver = new SnapshotReceiver(cfg, 128, asOf);
    const changed = new ChangedPoses();
    const shown = new Map();
    let repeats = 0;
    for (const t of v.ticks) {
      let result;
      for (const p of t.parts) {
        repeats += p.repeated.length;
        result = receiver.apply({
          tick: p.tick, baselineTick: p.baseline_tick, serverTimeUs: p.server_time_us, part: p.part,
          partCount: p.part_count, bodyCount: p.body_count, data: fromHex(p.data), removed: new Uint32Array(0),
          repeated: Uint32Array.from(p.repeated),
        });
      }
      assert.equal(result.status, "completed", `tick ${t.tick}`);
      for (const [e, pose] of changed.take(cfg, receiver.state(t.tick), [], result.setByTick)) shown.set(e, pose.p[0]);
      const want = asOf ? t.as_of : t.old;
      assert.deepEqual([0, 1, 2].map((e) => shown.get(e)), want.map(f), `tick ${t.tick}`);
    }
    assert.equal(repeats, 1, "the return to the baseline pose is repeated once");
    const last = v.ticks[v.ticks.length - 1];
    assert.notDeepEqual(last.as_of, last.old, "the vectors must show the fault the rule removes");
  });
}
