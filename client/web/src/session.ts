// One session with a vworld server over its WebSocket (docs/PROTOCOL.md, sections 1a and 4):
// Hello (plain) -> Accept (plain) -> sealed frames both ways; the TCP-only mode, so snapshots
// arrive as frames and inputs leave as frames. No drawing here: the page reads the state.
import sodium from "libsodium-wrappers";
import { ChangedPoses, SnapshotReceiver, defaultCodec, type CodecConfig, type Pose } from "./codec.js";
import { InterpolationBuffer } from "./interpolation.js";
import {
  FrameOpener, FrameReader, FrameSealer, P, buildAck, buildBye, buildCommand, buildHello, buildInput,
  buildMeshRequest, buildPing, frame, openEnvelope, parseToken, ready,
} from "./protocol.js";

export interface Entry {
  modelId: bigint;
  name: string;
  kind: number;
  meshHash: bigint;
  color: number; // RGBA, R in the top byte
  entity: number;
  pose: Pose;
  streamedOnly: boolean;
}

export interface Mesh {
  hash: bigint;
  vertices: Float32Array;
  indices: Uint32Array;
}

export interface SessionEvents {
  status?(text: string): void;
  catalogue?(added: Entry[], removedModelIds: bigint[]): void;
  mesh?(mesh: Mesh): void;
  correction?(head: Pose): void;
  refused?(result: CommandRefusal): void;
  // A Redirect was followed: the world shown is the new server's, every entry anew (the page
  // drops what it drew and draws `entries`).
  reset?(entries: Entry[]): void;
}

// What a Link tells its Session: the page's events, that a Redirect came, that it joined (Welcome)
// and that its WebSocket closed.
interface LinkEvents extends SessionEvents {
  redirect?(): void;
  joined?(): void;
  lost?(): void;
}

// A command the server refused: its CommandResult (docs/PROTOCOL.md, "Commands").
export interface CommandRefusal {
  sequence: number;
  kind: P.CommandKind;
  code: P.CommandCode;
  codeName: string; // "OutOfReach", ...; "code N" for a code newer than this page
  target: bigint;
  reason: string;
}

export interface MeshStore {
  get(hash: bigint): Promise<Mesh | undefined>;
  put(mesh: Mesh): Promise<void>;
}

const nowUs = () => performance.now() * 1000;
const toPose = (p: P.Pose | null): Pose =>
  p ? { q: [p.q().a(), p.q().b(), p.q().c(), p.q().d()], p: [p.p().x(), p.p().y(), p.p().z()] }
    : { q: [1, 0, 0, 0], p: [0, 0, 0] };

// One connection (its WebSocket, keys, snapshot state and interpolation buffer). The page's Session
// shows one; a Redirect opens a second beside it until that one streams (below).
class Link {
  connected = false;
  closed = false;
  error = "";
  snapshots = 0; // complete ticks received
  rttMs = 0;
  bytesIn = 0;
  tickRate = 60;
  clientId = 0n;
  avatar: bigint[] = [];
  spawn: Pose = { q: [1, 0, 0, 0], p: [0, 1.6, 0] };
  readonly refusals: CommandRefusal[] = []; // the newest 64
  readonly refusedByCode = new Map<string, number>();
  readonly entries = new Map<number, Entry>(); // by entity
  readonly buffer = new InterpolationBuffer();
  redirect?: { webAddress: string; token: string; reason: string }; // the newest Redirect
  hasPong = false;
  private receiver = new SnapshotReceiver(defaultCodec);
  private changed = new ChangedPoses();
  private reader = new FrameReader();
  private sealer?: FrameSealer;
  private opener?: FrameOpener;
  private kx?: { publicKey: Uint8Array; privateKey: Uint8Array };
  private token?: ReturnType<typeof parseToken>;
  private ticket?: string;
  private ws?: WebSocket;
  private offsetUs = 0; // server - local, from Pong
  private haveOffset = false;
  private srttUs = 0;
  private inputSeq = 1;
  private commandSeq = 1;
  private requested = new Set<bigint>();
  private timers: ReturnType<typeof setInterval>[] = [];

  constructor(public events: LinkEvents, private readonly meshes?: MeshStore) {}

  async connect(url: string, opts: { name: string; token?: string; width: number; height: number; fovY: number }) {
    await ready();
    if (opts.token?.startsWith(ARRIVAL_TICKET_PREFIX)) {
      // An open region's arrival ticket: keys by X25519 as always, the ticket places the avatar.
      this.ticket = opts.token;
      this.kx = sodium.crypto_kx_keypair();
    } else if (opts.token) {
      try {
        this.token = parseToken(opts.token);
      } catch (e) {
        // Nothing to connect with: say so where people look (the status line), not only the console.
        this.error = `the page's ?token= is not a connect token (${(e as Error).message}); mint one with vwtoken`;
        this.closed = true;
        this.events.status?.(`error: ${this.error}`);
        return;
      }
    } else {
      this.kx = sodium.crypto_kx_keypair();
    }
    const ws = new WebSocket(url);
    ws.binaryType = "arraybuffer";
    this.ws = ws;
    this.events.status?.(`connecting to ${url}`);
    ws.onopen = () => {
      const hello = buildHello({
        name: opts.name, token: this.token?.privatePart ?? this.ticket, keyExchange: this.kx?.publicKey,
        width: opts.width, height: opts.height, fovY: opts.fovY,
      });
      ws.send(frame(hello));
    };
    ws.onmessage = (m) => {
      if (this.error) return;
      const bytes = new Uint8Array(m.data as ArrayBuffer);
      this.bytesIn += bytes.length;
      try {
        for (const f of this.reader.feed(bytes)) this.onFrame(f.prefix, f.payload);
      } catch (e) {
        this.fail(`${(e as Error).message}`);
      }
    };
    ws.onclose = (c) => {
      this.connected = false;
      this.closed = true;
      for (const t of this.timers) clearInterval(t);
      this.events.status?.(`closed (${c.code}${c.reason ? " " + c.reason : ""})${this.error ? ": " + this.error : ""}`);
      this.events.lost?.();
    };
  }

  // Server time now, by the Ping/Pong offset (or the newest snapshot's time before the first Pong).
  serverTimeUs(): number {
    return nowUs() + this.offsetUs;
  }

  close(reason = "the page closed") {
    if (this.sealer && this.ws?.readyState === WebSocket.OPEN) this.send(buildBye(reason));
    this.ws?.close(1000);
  }

  sendInput(head: Pose, left: Pose, right: Pose) {
    if (!this.connected) return;
    this.send(buildInput(this.inputSeq++, nowUs(), head, left, right, this.receiver.latestComplete));
  }

  // Each returns the command's sequence (what a refusal names), or 0 when not connected.
  grab(hand: P.Hand, target: bigint): number {
    return this.command(P.CommandKind.Grab, hand, target);
  }
  release(hand: P.Hand, velocity: [number, number, number]): number {
    return this.command(P.CommandKind.Release, hand, 0n, velocity);
  }

  private command(kind: P.CommandKind, hand: P.Hand, target: bigint, velocity?: [number, number, number]): number {
    if (!this.connected) return 0;
    const seq = this.commandSeq++;
    this.send(buildCommand(seq, kind, hand, target, velocity));
    return seq;
  }

  private send(envelope: Uint8Array) {
    if (!this.sealer || !this.ws || this.ws.readyState !== WebSocket.OPEN) return;
    this.ws.send(this.sealer.seal(envelope));
  }

  private fail(message: string) {
    if (this.closed || this.error) return;
    this.error = message;
    console.error(`vworld: ${message}`);
    this.events.status?.(`error: ${message}`);
    this.ws?.close(4000, message.slice(0, 120)); // an application's code: 1002 is the browser's
  }

  private onFrame(prefix: Uint8Array, payload: Uint8Array) {
    const env = openEnvelope(this.opener ? this.opener.open(prefix, payload) : payload);
    switch (env.messageType()) {
      case P.Message.Accept: {
        const a = env.message(new P.Accept()) as P.Accept;
        if (this.token) {
          this.sealer = new FrameSealer(this.token.clientToServer);
          this.opener = new FrameOpener(this.token.serverToClient);
        } else {
          const pk = a.keyExchangeArray();
          if (!pk || pk.length !== 32) throw new Error("Accept.key_exchange: not 32 bytes");
          const k = sodiumKeys(this.kx!, pk);
          this.sealer = new FrameSealer(k.tx);
          this.opener = new FrameOpener(k.rx);
        }
        break;
      }
      case P.Message.Welcome: {
        const w = env.message(new P.Welcome()) as P.Welcome;
        this.clientId = w.clientId();
        this.tickRate = w.tickRate();
        this.avatar = [w.avatarHead(), w.avatarLeftHand(), w.avatarRightHand()];
        this.spawn = toPose(w.spawn());
        const wm = w.worldMin();
        const codec: CodecConfig = {
          worldMin: wm ? [wm.x(), wm.y(), wm.z()] : defaultCodec.worldMin,
          positionStep: w.positionStep(), positionBits: w.positionBits(), rotationBits: w.rotationBits(),
          exact: w.exactPoses(),
        };
        this.receiver = new SnapshotReceiver(codec, 128, w.snapshotAsOf());
        this.changed = new ChangedPoses();
        this.offsetUs = Number(w.serverTimeUs()) - nowUs();
        this.connected = true;
        this.events.status?.(`joined as client ${this.clientId}, ${this.tickRate} Hz`);
        this.events.joined?.();
        this.timers.push(setInterval(() => this.send(buildPing(nowUs())), 500));
        break;
      }
      case P.Message.Catalogue:
        void this.onCatalogue(env.message(new P.Catalogue()) as P.Catalogue);
        break;
      case P.Message.Meshes: {
        const m = env.message(new P.Meshes()) as P.Meshes;
        for (let i = 0; i < m.meshesLength(); ++i) {
          const d = m.meshes(i)!;
          const mesh = { hash: d.hash(), vertices: d.verticesArray()!.slice(), indices: d.indicesArray()!.slice() };
          void this.meshes?.put(mesh);
          this.events.mesh?.(mesh);
        }
        break;
      }
      case P.Message.Snapshot:
        this.onSnapshot(env.message(new P.Snapshot()) as P.Snapshot);
        break;
      case P.Message.Pong: {
        const p = env.message(new P.Pong()) as P.Pong;
        const t0 = Number(p.clientTimeUs()), t1 = nowUs();
        const hold = Math.min(p.serverHoldUs(), t1 - t0);
        const rtt = t1 - t0 - hold;
        const offset = Number(p.serverTimeUs()) - hold / 2 - (t0 + t1) / 2;
        this.srttUs = this.srttUs === 0 ? rtt : this.srttUs + (rtt - this.srttUs) / 8;
        this.rttMs = this.srttUs / 1000;
        this.offsetUs = this.haveOffset ? this.offsetUs + (offset - this.offsetUs) / 8 : offset;
        this.haveOffset = true;
        this.hasPong = true;
        break;
      }
      case P.Message.Correction: {
        const c = env.message(new P.Correction()) as P.Correction;
        this.events.correction?.(toPose(c.head()));
        break;
      }
      case P.Message.Error: {
        const e = env.message(new P.Error()) as P.Error;
        const text = `${P.ErrorCode[e.code()] ?? e.code()}: ${e.reason() ?? ""}`;
        if (e.fatal()) this.error = text;
        this.events.status?.(`server error ${text}`);
        break;
      }
      case P.Message.CommandResult: {
        const r = env.message(new P.CommandResult()) as P.CommandResult;
        const codeName = P.CommandCode[r.code()] ?? `code ${r.code()}`;
        const refusal: CommandRefusal = {
          sequence: r.sequence(), kind: r.kind(), code: r.code(), codeName, target: r.target(), reason: r.reason() ?? "",
        };
        this.refusals.push(refusal);
        if (this.refusals.length > 64) this.refusals.shift();
        this.refusedByCode.set(codeName, (this.refusedByCode.get(codeName) ?? 0) + 1);
        this.events.refused?.(refusal);
        break;
      }
      case P.Message.Redirect: {
        // Go to the server the avatar crossed into (docs/PROTOCOL.md, "Redirect"): the page
        // opens that server's WebSocket (web_address); its TCP address is for other clients.
        const r = env.message(new P.Redirect()) as P.Redirect;
        const webAddress = r.webAddress() ?? "", token = r.token() ?? "", reason = r.reason() ?? "";
        if (!webAddress) this.events.status?.(`redirected (${reason}) to ${r.address()}, which has no web address (no --http-port): staying`);
        else this.redirect = { webAddress, token, reason };
        this.events.redirect?.();
        break;
      }
      default:
        break; // a newer server's message: dropped
    }
  }

  private async onCatalogue(c: P.Catalogue) {
    const added: Entry[] = [];
    const removed: bigint[] = [];
    for (let i = 0; i < c.removedLength(); ++i) removed.push(c.removed(i)!);
    for (const id of removed) {
      for (const [e, entry] of this.entries) if (entry.modelId === id) this.entries.delete(e);
    }
    for (let i = 0; i < c.entriesLength(); ++i) {
      const e = c.entries(i)!;
      const entry: Entry = {
        modelId: e.modelId(), name: e.name() ?? "", kind: e.kind(), meshHash: e.meshHash(), color: e.color(),
        entity: e.entity(), pose: toPose(e.pose()), streamedOnly: e.streamedOnly(),
      };
      this.entries.set(entry.entity, entry);
      added.push(entry);
    }
    this.events.catalogue?.(added, removed);
    const missing: bigint[] = [];
    for (const entry of added) {
      const h = entry.meshHash;
      if (h === 0n || this.requested.has(h)) continue;
      this.requested.add(h);
      const cached = await this.meshes?.get(h);
      if (cached) this.events.mesh?.(cached);
      else missing.push(h);
    }
    for (let i = 0; i < missing.length; i += 4096) this.send(buildMeshRequest(missing.slice(i, i + 4096)));
  }

  // World seconds per wall second in the newest snapshot (< 1: the server is overloaded and
  // slows its world uniformly; docs/PROTOCOL.md, section 7).
  timeDilation = 1;
  decodeMs = 0; // time spent in onSnapshot (decode, dequantise, buffer), summed; for the stats
  private onSnapshot(s: P.Snapshot) {
    const t0 = performance.now();
    try {
      this.applySnapshot(s);
    } finally {
      this.decodeMs += performance.now() - t0;
    }
  }
  private applySnapshot(s: P.Snapshot) {
    const removed = s.removedArray() ?? new Uint32Array(0);
    const result = this.receiver.apply({
      tick: s.tick(), baselineTick: s.baselineTick(), serverTimeUs: Number(s.serverTimeUs()), part: s.part(),
      partCount: s.partCount(), bodyCount: s.bodyCount(), data: s.dataArray() ?? new Uint8Array(0), removed,
      repeated: s.repeatedArray() ?? undefined,
    });
    if (result.status !== "completed") return;
    ++this.snapshots;
    this.timeDilation = s.timeDilation();
    const tick = s.tick();
    const poses = this.changed.take(this.receiver.cfg, this.receiver.state(tick)!, removed, result.setByTick);
    this.buffer.push(tick, Number(s.serverTimeUs()), poses);
    for (const e of removed) this.buffer.remove(e);
    if (!this.haveOffset) this.offsetUs = Number(s.serverTimeUs()) - nowUs();
    this.send(buildAck(tick));
  }

  // Its interpolation buffer is current at the render time `delayUs` behind the server's clock
  // (so it can be shown without a gap), as the C++ Connection decides when to switch.
  // Every complete tick is pushed (one that changed nothing, empty), so the buffer's newest time
  // is the newest tick's.
  warm(delayUs: number): boolean {
    return this.connected && this.hasPong && this.snapshots > 0 &&
      this.buffer.newestServerTime() >= this.serverTimeUs() - delayUs;
  }
}

const ARRIVAL_TICKET_PREFIX = "vwh1."; // net::kArrivalTicketPrefix (docs/PROTOCOL.md, section 4a)

// One entry of GET /directory (docs/OPERATIONS.md, "Finding a region").
interface Listing {
  name: string;
  serving: boolean;
  web_address: string;
}

// The page's session with the world: one Link shown; on a Redirect a second Link to the new
// server streams beside it (the same head and hands sent to both) until its interpolation buffer
// covers the render time, then it is shown and the old one says Bye. The page reads the shown
// Link's state through the getters below, so a crossing is one switch between two frames.
// When the shown Link's server goes away without a Redirect (killed: a standby takes its region
// over), the page asks GET /directory of the region servers it knows where its region is served
// now and joins there as a new client, as the C++ Connection::set_directory does.
export class Session {
  private link: Link;
  private next?: Link;
  private followed = ""; // the token of the Redirect followed (each is one-time)
  private opts?: { name: string; token?: string; width: number; height: number; fovY: number };
  private url = ""; // the shown Link's
  private nextUrl = "";
  redirects = 0;
  redirectFailure = "";
  private snapshotsBefore = 0; // of the Links shown before this one
  private bytesBefore = 0;
  private decodeBefore = 0;
  // Web addresses (HOST:PORT) of region servers that answer GET /directory: the page's own, those
  // Redirects named and those the directory listed. The region the directory names for the shown
  // Link's server ("" until learnt).
  private readonly known: string[] = [];
  region = "";
  directoryReconnects = 0; // joins through the directory after a lost server
  directoryFailure = ""; // why the last lookup gave up ("" when none did)
  private finding = false; // looking the region up after a lost server
  private closing = false;
  private learning?: ReturnType<typeof setTimeout>;
  constructor(private readonly events: SessionEvents, private readonly meshes?: MeshStore) {
    this.link = this.newLink();
  }

  private newLink(): Link {
    const link = new Link({}, this.meshes);
    const forward: LinkEvents = {
      status: (t) => { if (link === this.link) this.events.status?.(t); },
      catalogue: (a, r) => { if (link === this.link) this.events.catalogue?.(a, r); },
      mesh: (m) => this.events.mesh?.(m),
      correction: (h) => { if (link === this.link) this.events.correction?.(h); },
      refused: (r) => { if (link === this.link) this.events.refused?.(r); },
      redirect: () => { if (link === this.link) this.follow(); },
      joined: () => { if (link === this.link) this.learnRegion(); },
      lost: () => { if (link === this.link && !this.next && !link.error) void this.findRegion(); },
    };
    link.events = forward;
    return link;
  }

  get connected() { return this.link.connected; }
  get closed() { return this.link.closed && !this.next && !this.finding; }
  get error() { return this.link.error; }
  get snapshots() { return this.snapshotsBefore + this.link.snapshots; }
  get rttMs() { return this.link.rttMs; }
  get bytesIn() { return this.bytesBefore + this.link.bytesIn + (this.next?.bytesIn ?? 0); }
  get tickRate() { return this.link.tickRate; }
  get clientId() { return this.link.clientId; }
  get avatar() { return this.link.avatar; }
  get spawn() { return this.link.spawn; }
  get refusals() { return this.link.refusals; }
  get refusedByCode() { return this.link.refusedByCode; }
  get entries() { return this.link.entries; }
  get buffer() { return this.link.buffer; }
  get timeDilation() { return this.link.timeDilation; }
  get decodeMs() { return this.decodeBefore + this.link.decodeMs; }

  async connect(url: string, opts: { name: string; token?: string; width: number; height: number; fovY: number }) {
    this.url = url;
    this.opts = opts;
    this.know(webAddressOf(url));
    await this.link.connect(url, opts);
  }
  serverTimeUs(): number { return this.link.serverTimeUs(); }
  close(reason = "the page closed") {
    this.closing = true;
    this.next?.close(reason);
    this.link.close(reason);
  }
  sendInput(head: Pose, left: Pose, right: Pose) {
    this.link.sendInput(head, left, right);
    this.next?.sendInput(head, left, right); // the same avatar on both while both stream
    if (this.next) this.trySwitch();
  }
  grab(hand: P.Hand, target: bigint): number { return this.link.grab(hand, target); }
  release(hand: P.Hand, velocity: [number, number, number]): number { return this.link.release(hand, velocity); }
  isOwn(entry: Entry): boolean { return this.link.avatar.includes(entry.modelId); }

  // The render delay the page draws at (main.ts: 2.5 ticks), for the switch's warm test.
  renderDelayUs = () => 2.5e6 / this.link.tickRate;

  private follow() {
    const r = this.link.redirect;
    if (!r || this.next || r.token === this.followed || !this.opts) return;
    this.followed = r.token;
    const url = redirectUrl(this.url, r.webAddress);
    this.know(r.webAddress);
    this.events.status?.(`${r.reason}: joining ${url}`);
    const next = this.newLink();
    this.next = next;
    this.nextUrl = url;
    void next.connect(url, { ...this.opts, token: r.token });
    const poll = setInterval(() => {
      if (this.next !== next) return clearInterval(poll);
      if (next.closed || next.error) {
        this.redirectFailure = `following the Redirect to ${url}: ${next.error || "closed"}`;
        this.events.status?.(`error: ${this.redirectFailure}`);
        this.next = undefined;
        return clearInterval(poll);
      }
      this.trySwitch();
    }, 10);
  }

  private trySwitch() {
    const next = this.next;
    if (!next || !next.warm(this.renderDelayUs())) return;
    const old = this.link;
    this.snapshotsBefore += old.snapshots;
    this.bytesBefore += old.bytesIn;
    this.decodeBefore += old.decodeMs;
    this.link = next;
    this.next = undefined;
    ++this.redirects;
    this.redirectFailure = "";
    this.url = this.nextUrl;
    old.close(`redirected to ${this.url}`);
    this.events.reset?.([...next.entries.values()]);
    this.events.status?.(`joined as client ${next.clientId}, ${next.tickRate} Hz (redirected)`);
    this.region = ""; // the new server's, learnt again
    this.learnRegion();
  }

  private know(webAddress: string) {
    if (webAddress && !this.known.includes(webAddress)) this.known.push(webAddress);
  }

  // GET /directory of the known servers in turn (the shown one first) until one answers; `self`
  // is the region of the shown server when it answered (its own "self" field).
  private async askDirectory(): Promise<(Listing[] & { self?: string }) | null> {
    const own = webAddressOf(this.url);
    const scheme = this.url.startsWith("wss:") ? "https" : "http";
    for (const address of [own, ...this.known.filter((a) => a !== own)]) {
      try {
        const r = await fetch(`${scheme}://${address}/directory`, { cache: "no-store", signal: AbortSignal.timeout(1000) });
        if (!r.ok) continue;
        const d = (await r.json()) as { regions?: Listing[]; worlds?: Listing[]; self?: string };
        const listed: Listing[] & { self?: string } = [...(d.regions ?? []), ...(d.worlds ?? [])];
        for (const e of listed) this.know(e.web_address);
        if (address === own && d.self) listed.self = d.self;
        return listed;
      } catch {
        // down or not a region server: the next one
      }
    }
    return null;
  }

  // Once streaming: which region the directory lists for the shown server (again every second,
  // for at most 10 s, until it is listed; nothing to learn from a server that is no region's).
  private learnRegion(tries = 10) {
    clearTimeout(this.learning);
    const link = this.link;
    void this.askDirectory().then((listed) => {
      if (link !== this.link || !link.connected || this.region) return;
      // The server's own word first: the page may be open at another name of its host.
      this.region = listed?.self ?? listed?.find((e) => e.web_address === webAddressOf(this.url))?.name ?? "";
      if (!this.region && listed && tries > 1) this.learning = setTimeout(() => this.learnRegion(tries - 1), 1000);
    });
  }

  // The shown server is gone without a Redirect: every 250 ms, for at most 30 s, ask the directory
  // where the region is served now and join there as a new client (a new avatar at that server's
  // spawn). While a killed server's entry still names it (until its heartbeat lapses and a standby
  // claims the region), joining it fails at once and the lookup goes on.
  private async findRegion() {
    if (this.finding || this.closing || !this.opts) return;
    this.finding = true;
    const lost = webAddressOf(this.url);
    const deadline = performance.now() + 30000;
    const what = () => (this.region ? `region ${this.region}` : "its region");
    this.events.status?.(`lost ${lost}: asking the directory where ${what()} is served now`);
    let tries = 0;
    while (!this.closing) {
      await new Promise((r) => setTimeout(r, 250));
      ++tries;
      const listed = await this.askDirectory();
      if (!this.region) this.region = listed?.find((e) => e.web_address === lost)?.name ?? "";
      const to = listed?.find((e) => e.name === this.region && e.serving && e.web_address)?.web_address;
      if (to && !this.closing) {
        const url = redirectUrl(this.url, to);
        this.events.status?.(`${what()} is served at ${to}: joining ${url} (try ${tries})`);
        const link = this.newLink();
        this.snapshotsBefore += this.link.snapshots;
        this.bytesBefore += this.link.bytesIn;
        this.decodeBefore += this.link.decodeMs;
        this.link = link; // shown at once: the page draws the new server's world as it comes
        this.url = url;
        this.events.reset?.([]);
        await link.connect(url, this.opts); // the page's own token, if any (a Redirect's is one-time)
        const joined = await new Promise<boolean>((resolve) => {
          const poll = setInterval(() => {
            if (link.connected || link.closed || this.closing) {
              clearInterval(poll);
              resolve(link.connected);
            }
          }, 20);
        });
        if (joined && link === this.link) {
          ++this.directoryReconnects;
          this.directoryFailure = "";
          this.finding = false;
          this.learnRegion();
          return;
        }
      }
      if (performance.now() >= deadline) {
        this.directoryFailure = `the connection to ${lost} was lost and the directory named no server for ${what()} within 30 s`;
        this.events.status?.(`error: ${this.directoryFailure}`);
        break;
      }
      this.events.status?.(`lost ${lost}: asking the directory where ${what()} is served now (try ${tries})`);
    }
    this.finding = false;
  }
}

// HOST:PORT of a WebSocket URL (ws://HOST:PORT/ws).
function webAddressOf(url: string): string {
  try {
    return new URL(url).host;
  } catch {
    return "";
  }
}

// The new server's WebSocket: ws:// or wss:// as the page's own, at HOST:PORT/ws.
export function redirectUrl(current: string, webAddress: string): string {
  const scheme = current.startsWith("wss:") ? "wss" : "ws";
  return `${scheme}://${webAddress}/ws`;
}

function sodiumKeys(kx: { publicKey: Uint8Array; privateKey: Uint8Array }, serverPk: Uint8Array) {
  // crypto_kx as the client: rx = server -> client, tx = client -> server.
  const k = sodium.crypto_kx_client_session_keys(kx.publicKey, kx.privateKey, serverPk);
  return { rx: k.sharedRx, tx: k.sharedTx };
}
