// The pose encoding and snapshot deltas (docs/PROTOCOL.md, sections 6 and 7): the decoder side
// only, in the same shape as net/src/pose_codec.cpp and net/src/snapshot.cpp. Pure: no DOM.

export interface CodecConfig {
  worldMin: [number, number, number];
  positionStep: number;
  positionBits: number; // P
  rotationBits: number; // B
  exact: boolean;
}

export const defaultCodec: CodecConfig = {
  worldMin: [-524.288, -524.288, -524.288],
  positionStep: 0.0005,
  positionBits: 21,
  rotationBits: 13,
  exact: false,
};

// A pose as the book writes it: q = (a, b, c, d) = (w, x, y, z), then p.
export interface Pose {
  q: [number, number, number, number];
  p: [number, number, number];
}

// Seven codes: u_x u_y u_z, the dropped index i, the three smallest-three codes (or, exact,
// seven float bit patterns).
export type Quantised = Uint32Array;

export class BitReader {
  private pos = 0;
  failed = false;
  constructor(private readonly bytes: Uint8Array) {}
  bitsLeft(): number {
    return this.bytes.length * 8 - this.pos;
  }
  // Up to 32 bits, least-significant first.
  read(bits: number): number {
    if (this.failed || bits > 32 || bits > this.bitsLeft()) {
      this.failed = true;
      this.pos = this.bytes.length * 8;
      return 0;
    }
    let value = 0;
    let got = 0;
    while (got < bits) {
      const offset = this.pos % 8;
      const n = Math.min(8 - offset, bits - got);
      const chunk = (this.bytes[this.pos >> 3] >> offset) & ((1 << n) - 1);
      value += chunk * 2 ** got; // no sign trouble at 32 bits
      got += n;
      this.pos += n;
    }
    return value;
  }
  readBool(): boolean {
    return this.read(1) === 1;
  }
  readExpGolomb(): number {
    let zeros = 0;
    while (!this.readBool()) {
      if (this.failed || ++zeros > 32) {
        this.failed = true;
        return 0;
      }
    }
    const x = 2 ** zeros + (zeros > 0 ? this.read(zeros) : 0);
    return x - 1;
  }
}

const kInvSqrt2 = 0.7071067811865476;
const maxCode = (bits: number) => 2 ** bits - 1;
const rotationCentre = (bits: number) => 2 ** (bits - 1) - 1;
const rotationStep = (bits: number) => kInvSqrt2 / rotationCentre(bits);
const unzigzag = (z: number) => (z % 2 === 0 ? z / 2 : -(z + 1) / 2);

const f32 = new Float32Array(1);
const u32 = new Uint32Array(f32.buffer);
function bitsToFloat(b: number): number {
  u32[0] = b;
  return f32[0];
}
const fround = Math.fround;

export function dequantise(cfg: CodecConfig, v: Quantised): Pose {
  if (cfg.exact) {
    return {
      p: [bitsToFloat(v[0]), bitsToFloat(v[1]), bitsToFloat(v[2])],
      q: [bitsToFloat(v[3]), bitsToFloat(v[4]), bitsToFloat(v[5]), bitsToFloat(v[6])],
    };
  }
  const step = cfg.positionStep;
  const p: [number, number, number] = [
    fround(cfg.worldMin[0] + v[0] * step),
    fround(cfg.worldMin[1] + v[1] * step),
    fround(cfg.worldMin[2] + v[2] * step),
  ];
  const s = rotationStep(cfg.rotationBits);
  const centre = rotationCentre(cfg.rotationBits);
  const q = [0, 0, 0, 0];
  const largest = v[3] & 3;
  let sum = 0;
  let k = 4;
  for (let i = 0; i < 4; ++i) {
    if (i === largest) continue;
    q[i] = (v[k++] - centre) * s;
    sum += q[i] * q[i];
  }
  q[largest] = Math.sqrt(Math.max(0, 1 - sum));
  const n = Math.sqrt(sum + q[largest] * q[largest]);
  return { p, q: [fround(q[0] / n), fround(q[1] / n), fround(q[2] / n), fround(q[3] / n)] };
}

class DecodeError extends Error {}
const fail = (m: string): never => {
  throw new DecodeError(m);
};

function readExact(r: BitReader): Quantised {
  const q = new Uint32Array(7);
  for (let i = 0; i < 7; ++i) q[i] = r.read(32);
  if (r.failed) fail("pose: ran out of bits");
  for (let i = 0; i < 7; ++i) if (!Number.isFinite(bitsToFloat(q[i]))) fail("pose: a non-finite float");
  if (q[3] === 0 && q[4] === 0 && q[5] === 0 && q[6] === 0) fail("pose: zero quaternion");
  return q;
}

export function readPose(r: BitReader, cfg: CodecConfig): Quantised {
  if (cfg.exact) return readExact(r);
  const q = new Uint32Array(7);
  for (let i = 0; i < 3; ++i) q[i] = r.read(cfg.positionBits);
  q[3] = r.read(2);
  for (let i = 4; i < 7; ++i) q[i] = r.read(cfg.rotationBits);
  if (r.failed) fail("pose: ran out of bits");
  for (let i = 4; i < 7; ++i) {
    if (q[i] > 2 * rotationCentre(cfg.rotationBits)) fail("pose: rotation code 2^B - 1 is never written");
  }
  return q;
}

const kPosDeltaBits = [0, 6, 12];
const kRotDeltaBits = [0, 4, 8];

function readComponent(r: BitReader, base: number, absBits: number, max: number, widths: number[]): number {
  const c = r.read(2);
  if (c === 3) {
    const v = r.read(absBits);
    if (r.failed || v > max) fail("pose delta: value outside its range");
    return v;
  }
  if (widths[c] >= absBits) fail("pose delta: a class no encoder writes for this width");
  const v = base + (widths[c] > 0 ? unzigzag(r.read(widths[c])) : 0);
  if (r.failed || v < 0 || v > max) fail("pose delta: value outside its range");
  return v;
}

export function readPoseDelta(r: BitReader, cfg: CodecConfig, base: Quantised): Quantised {
  if (cfg.exact) return readExact(r);
  const q = Uint32Array.from(base);
  const pos = r.readBool();
  const rot = r.readBool();
  if (r.failed) fail("pose delta: ran out of bits");
  if (!pos && !rot) fail("pose delta: neither position nor rotation changed");
  if (pos) {
    for (let i = 0; i < 3; ++i) {
      q[i] = readComponent(r, base[i], cfg.positionBits, maxCode(cfg.positionBits), kPosDeltaBits);
    }
  }
  if (rot) {
    const rotMax = 2 * rotationCentre(cfg.rotationBits);
    q[3] = r.read(2);
    if (q[3] === base[3]) {
      for (let i = 4; i < 7; ++i) q[i] = readComponent(r, base[i], cfg.rotationBits, rotMax, kRotDeltaBits);
    } else {
      for (let i = 4; i < 7; ++i) q[i] = r.read(cfg.rotationBits);
    }
    if (r.failed) fail("pose delta: ran out of bits");
    for (let i = 4; i < 7; ++i) if (q[i] > rotMax) fail("pose delta: rotation code 2^B - 1 is never written");
  }
  const same = (from: number, to: number) => {
    for (let i = from; i < to; ++i) if (q[i] !== base[i]) return false;
    return true;
  };
  if (pos && same(0, 3)) fail("pose delta: position flagged as changed but equal to the baseline");
  if (rot && same(3, 7)) fail("pose delta: rotation flagged as changed but equal to the baseline");
  return q;
}

// Snapshot.repeated, checked: ascending, at most 256, each held by the baseline, none also in
// the part's records or removed (docs/PROTOCOL.md, section 7).
function checkRepeated(part: SnapshotPart, base: TickState | null,
                       records: Array<[number, Quantised]>): Uint32Array {
  const repeated = part.repeated ?? new Uint32Array(0);
  if (repeated.length > 256) fail(`Snapshot.repeated has ${repeated.length} entities; at most 256`);
  let k = 0;
  for (let i = 0; i < repeated.length; ++i) {
    const e = repeated[i];
    if (i > 0 && e <= repeated[i - 1]) fail(`Snapshot.repeated is not strictly ascending at index ${i}`);
    if (!base?.has(e)) fail(`Snapshot.repeated names entity ${e}, which its baseline does not hold`);
    while (k < records.length && records[k][0] < e) ++k;
    if ((k < records.length && records[k][0] === e) || part.removed.includes(e)) {
      fail(`Snapshot.repeated names entity ${e}, which the same part also sends or removes`);
    }
  }
  return repeated;
}

// One Snapshot part, as the envelope gives it.
export interface SnapshotPart {
  tick: number;
  baselineTick: number;
  serverTimeUs: number;
  part: number;
  partCount: number;
  bodyCount: number;
  data: Uint8Array;
  removed: Uint32Array;
  // Snapshot.repeated: entities at their baseline pose as of this tick (absent: none).
  repeated?: Uint32Array;
}

// A complete tick's state: the quantised pose of every entity the client holds.
export type TickState = Map<number, Quantised>;

// The records of one part against its baseline: [entity, pose] in ascending entity order.
export function decodePart(cfg: CodecConfig, part: SnapshotPart, baseline: TickState | null,
                           maxEntities = 1 << 20): Array<[number, Quantised]> {
  const r = new BitReader(part.data);
  const out: Array<[number, Quantised]> = [];
  let previous = -1;
  for (let i = 0; i < part.bodyCount; ++i) {
    const gap = r.readExpGolomb();
    if (r.failed) fail(`Snapshot.data: ran out of bits in the index of record ${i}`);
    const entity = previous + 1 + gap;
    if (entity >= maxEntities) fail(`Snapshot.data: record ${i} names entity ${entity}, past the limit`);
    previous = entity;
    const base = baseline?.get(entity);
    out.push([entity, base ? readPoseDelta(r, cfg, base) : readPose(r, cfg)]);
  }
  if (r.bitsLeft() >= 8) fail(`Snapshot.data: ${r.bitsLeft() >> 3} bytes left after the records`);
  if (r.bitsLeft() > 0 && r.read(r.bitsLeft()) !== 0) fail("Snapshot.data: padding bits are not zero");
  return out;
}

export type PartStatus = "applied" | "completed" | "duplicate" | "stale" | "no-baseline";

interface Pending {
  state: TickState;
  setByTick: number[]; // the entities this tick's records and repeats set (as of this tick)
  removed: number[];
  baselineTick: number;
  partCount: number;
  received: boolean[];
  got: number;
  serverTimeUs: number;
}

// The client's rules of section 7: parts applied against a held baseline, ticks complete when
// every part is in, the newest 128 complete states kept; Ack the latest complete tick.
// What a completed tick changed, as the C++ client's pushed_/changed_ do: the entities whose
// quantised pose differs from the one last taken, dequantised (a delta carries the bodies that
// moved since its baseline, and unchanged ones share their baseline's array: most of 1,000 still
// bodies cost one comparison, not a dequantise). Removed entities are forgotten.
export class ChangedPoses {
  private pushed = new Map<number, Quantised>();
  private hidden = new Set<number>(); // as of: removed, and not set by a tick since
  // setByTick (Welcome.snapshot_as_of): only those entities, and ones never taken (nor removed
  // since), are newer than what was taken; an inherited value may be older than one a newer tick
  // already gave.
  take(cfg: CodecConfig, state: TickState, removed: Iterable<number>,
       setByTick: readonly number[] | null = null): Array<[number, Pose]> {
    for (const e of removed) {
      this.pushed.delete(e);
      if (setByTick !== null) this.hidden.add(e);
    }
    const out: Array<[number, Pose]> = [];
    const takeOne = (e: number, q: Quantised) => {
      const last = this.pushed.get(e);
      if (last === q || (last && last.length === q.length && last.every((x, i) => x === q[i]))) return;
      this.pushed.set(e, q);
      out.push([e, dequantise(cfg, q)]);
    };
    if (setByTick === null) {
      for (const [e, q] of state) takeOne(e, q);
      return out;
    }
    for (const e of setByTick) {
      const q = state.get(e);
      if (!q) continue;
      this.hidden.delete(e);
      takeOne(e, q);
    }
    for (const [e, q] of state) if (!this.pushed.has(e) && !this.hidden.has(e)) takeOne(e, q);
    return out;
  }
}

// asOf (Welcome.snapshot_as_of): Snapshot.repeated is applied and each completed tick reports the
// entities it set (`setByTick`); off (older servers), a complete tick's whole state is newest.
export class SnapshotReceiver {
  private complete = new Map<number, TickState>();
  private pending = new Map<number, Pending>();
  latestComplete = 0;
  latestServerTimeUs = 0;
  constructor(public cfg: CodecConfig, private readonly historyTicks = 128, readonly asOf = false) {}

  // Throws on a malformed part (the session should end: the server sent nonsense). `setByTick`:
  // on completion in asOf mode, the entities the tick's records and repeats set; else null.
  apply(part: SnapshotPart): {
    status: PartStatus; changed: Array<[number, Quantised]>; removed: number[]; setByTick: number[] | null;
  } {
    const none = { changed: [], removed: [], setByTick: null };
    if (part.partCount === 0 || part.part >= part.partCount) fail("Snapshot: part outside part_count");
    if (part.baselineTick >= part.tick && part.baselineTick !== 0) fail("Snapshot: baseline_tick not below tick");
    if (this.complete.has(part.tick)) return { status: "duplicate", ...none };
    if (part.tick < this.latestComplete) return { status: "stale", ...none };
    let base: TickState | null = null;
    if (part.baselineTick !== 0) {
      base = this.complete.get(part.baselineTick) ?? null;
      if (!base) return { status: "no-baseline", ...none };
    }
    let p = this.pending.get(part.tick);
    if (p && (p.baselineTick !== part.baselineTick || p.partCount !== part.partCount)) {
      fail("Snapshot: parts of one tick disagree on baseline_tick or part_count");
    }
    if (p?.received[part.part]) return { status: "duplicate", ...none };
    const records = decodePart(this.cfg, part, base);
    const repeated = this.asOf ? checkRepeated(part, base, records) : [];
    if (!p) {
      p = {
        state: new Map(base ?? []),
        setByTick: [],
        removed: [],
        baselineTick: part.baselineTick,
        partCount: part.partCount,
        received: new Array(part.partCount).fill(false),
        got: 0,
        serverTimeUs: part.serverTimeUs,
      };
      this.pending.set(part.tick, p);
    }
    p.received[part.part] = true;
    ++p.got;
    for (const [e, q] of records) {
      p.state.set(e, q);
      p.setByTick.push(e);
    }
    const removed = Array.from(part.removed);
    for (const e of removed) {
      p.state.delete(e);
      p.removed.push(e);
    }
    for (const e of repeated) if (p.state.has(e)) p.setByTick.push(e);
    if (p.got < p.partCount) return { status: "applied", changed: records, removed, setByTick: null };
    this.pending.delete(part.tick);
    this.complete.set(part.tick, p.state);
    this.latestComplete = part.tick;
    this.latestServerTimeUs = p.serverTimeUs;
    for (const t of [...this.pending.keys()]) if (t < part.tick) this.pending.delete(t);
    for (const t of [...this.complete.keys()]) if (part.tick - t >= this.historyTicks) this.complete.delete(t);
    return { status: "completed", changed: records, removed, setByTick: this.asOf ? p.setByTick : null };
  }

  state(tick: number): TickState | undefined {
    return this.complete.get(tick);
  }
}
