// The wire: TCP frames (u32 LE length + payload) sealed with ChaCha20-Poly1305 IETF after Accept
// (docs/PROTOCOL.md sections 3 and 4, net/src/channel.cpp), and the envelopes the page sends.
// Over the WebSocket each binary message is one such frame, length prefix included.
import * as flatbuffers from "flatbuffers";
import sodium from "libsodium-wrappers";
import * as P from "../gen/vw_generated.js";
import type { Pose } from "./codec.js";

export const kProtocolVersion = 2;
export const kMaxServerFrameBytes = 16 << 20; // a Meshes frame
export const kFrameTagBytes = 16;

export async function ready(): Promise<typeof sodium> {
  await sodium.ready;
  return sodium;
}

function nonce(counter: number, direction: number): Uint8Array {
  const n = new Uint8Array(12);
  const v = new DataView(n.buffer);
  v.setBigUint64(0, BigInt(counter), true);
  v.setUint32(8, direction, true);
  return n;
}

export const ClientToServer = 0;
export const ServerToClient = 1;

// One direction's sealer or opener; frames are numbered 0, 1, 2, ... (never sent).
export class FrameSealer {
  private next = 0;
  constructor(private readonly key: Uint8Array) {}
  seal(envelope: Uint8Array): Uint8Array {
    const n = envelope.length + kFrameTagBytes;
    const out = new Uint8Array(4 + n);
    new DataView(out.buffer).setUint32(0, n, true);
    const sealed = sodium.crypto_aead_chacha20poly1305_ietf_encrypt(
      envelope, out.subarray(0, 4), null, nonce(this.next++, ClientToServer), this.key);
    out.set(sealed, 4);
    return out;
  }
}

export class FrameOpener {
  private next = 0;
  constructor(private readonly key: Uint8Array) {}
  // A frame's payload with its 4 prefix bytes (the associated data); throws when it fails.
  open(prefix: Uint8Array, payload: Uint8Array): Uint8Array {
    return sodium.crypto_aead_chacha20poly1305_ietf_decrypt(
      null, payload, prefix, nonce(this.next++, ServerToClient), this.key);
  }
}

// Splits a byte stream into frames (the server sends one per message; this also takes more).
export class FrameReader {
  private buf = new Uint8Array(0);
  feed(bytes: Uint8Array): Array<{ prefix: Uint8Array; payload: Uint8Array }> {
    const joined = new Uint8Array(this.buf.length + bytes.length);
    joined.set(this.buf);
    joined.set(bytes, this.buf.length);
    const out = [];
    let at = 0;
    while (joined.length - at >= 4) {
      const n = new DataView(joined.buffer, joined.byteOffset + at).getUint32(0, true);
      if (n === 0 || n > kMaxServerFrameBytes) throw new Error(`frame length ${n}: not a vworld server`);
      if (joined.length - at < 4 + n) break;
      out.push({ prefix: joined.slice(at, at + 4), payload: joined.slice(at + 4, at + 4 + n) });
      at += 4 + n;
    }
    this.buf = joined.slice(at);
    return out;
  }
}

export function frame(envelope: Uint8Array): Uint8Array {
  const out = new Uint8Array(4 + envelope.length);
  new DataView(out.buffer).setUint32(0, envelope.length, true);
  out.set(envelope, 4);
  return out;
}

export function openEnvelope(bytes: Uint8Array): P.Envelope {
  const bb = new flatbuffers.ByteBuffer(bytes);
  if (!P.Envelope.bufferHasIdentifier(bb)) throw new Error('not an Envelope: no "VWLD" identifier');
  return P.Envelope.getRootAsEnvelope(bb);
}

function finish(b: flatbuffers.Builder, type: P.Message, offset: flatbuffers.Offset): Uint8Array {
  b.finish(P.Envelope.createEnvelope(b, type, offset), "VWLD");
  return b.asUint8Array().slice();
}

export interface HelloArgs {
  name: string;
  token?: string; // the private part, base64url (a vwt1. token's)
  keyExchange?: Uint8Array;
  width: number;
  height: number;
  fovY: number; // radians, symmetric
}

export function buildHello(a: HelloArgs): Uint8Array {
  const b = new flatbuffers.Builder(256);
  const name = b.createString(a.name);
  const token = a.token ? b.createString(a.token) : 0;
  const kx = a.keyExchange ? P.Hello.createKeyExchangeVector(b, a.keyExchange) : 0;
  const halfX = Math.atan(Math.tan(a.fovY / 2) * (a.width / a.height));
  const display = P.Display.createDisplay(b, a.width, a.height, -halfX, halfX, a.fovY / 2, -a.fovY / 2, 0.064);
  P.Hello.startHello(b);
  P.Hello.addProtocolVersion(b, kProtocolVersion);
  P.Hello.addClientName(b, name);
  P.Hello.addDisplay(b, display);
  if (token) P.Hello.addAuthToken(b, token);
  P.Hello.addTcpOnly(b, true); // a browser has no UDP: the protocol's TCP-only mode
  if (kx) P.Hello.addKeyExchange(b, kx);
  return finish(b, P.Message.Hello, P.Hello.endHello(b));
}

const pose = (b: flatbuffers.Builder, p: Pose) =>
  P.Pose.createPose(b, p.q[0], p.q[1], p.q[2], p.q[3], p.p[0], p.p[1], p.p[2]);

export function buildInput(sequence: number, clientTimeUs: number, head: Pose, left: Pose, right: Pose,
                           ackTick: number): Uint8Array {
  const b = new flatbuffers.Builder(128);
  P.Input.startInput(b);
  P.Input.addSequence(b, sequence);
  P.Input.addClientTimeUs(b, BigInt(Math.round(clientTimeUs)));
  P.Input.addHead(b, pose(b, head));
  P.Input.addLeftHand(b, pose(b, left));
  P.Input.addRightHand(b, pose(b, right));
  P.Input.addAckTick(b, ackTick);
  return finish(b, P.Message.Input, P.Input.endInput(b));
}

export function buildAck(tick: number): Uint8Array {
  const b = new flatbuffers.Builder(32);
  return finish(b, P.Message.Ack, P.Ack.createAck(b, tick));
}

export function buildPing(clientTimeUs: number): Uint8Array {
  const b = new flatbuffers.Builder(32);
  return finish(b, P.Message.Ping, P.Ping.createPing(b, BigInt(Math.round(clientTimeUs))));
}

export function buildMeshRequest(hashes: bigint[]): Uint8Array {
  const b = new flatbuffers.Builder(64 + 8 * hashes.length);
  const v = P.MeshRequest.createHashesVector(b, hashes);
  return finish(b, P.Message.MeshRequest, P.MeshRequest.createMeshRequest(b, v));
}

export function buildCommand(sequence: number, kind: P.CommandKind, hand: P.Hand, target: bigint,
                             velocity: [number, number, number] = [0, 0, 0]): Uint8Array {
  const b = new flatbuffers.Builder(96);
  P.Command.startCommand(b);
  P.Command.addSequence(b, sequence);
  P.Command.addKind(b, kind);
  P.Command.addHand(b, hand);
  P.Command.addTarget(b, target);
  P.Command.addImpulse(b, P.Vec3.createVec3(b, 0, 0, 0));
  P.Command.addReleaseVelocity(b, P.Vec3.createVec3(b, velocity[0], velocity[1], velocity[2]));
  return finish(b, P.Message.Command, P.Command.endCommand(b));
}

export function buildBye(reason: string): Uint8Array {
  const b = new flatbuffers.Builder(64);
  const r = b.createString(reason);
  return finish(b, P.Message.Bye, P.Bye.createBye(b, r));
}

// A vwt1. token (docs/PROTOCOL.md, section 4): the keys and client id from its public part, the
// private part for Hello.auth_token.
export interface ConnectToken {
  clientId: bigint;
  clientToServer: Uint8Array;
  serverToClient: Uint8Array;
  privatePart: string; // base64url without padding
}

function base64urlDecode(s: string): Uint8Array {
  const b64 = s.replace(/-/g, "+").replace(/_/g, "/") + "===".slice((s.length + 3) % 4);
  const bin = atob(b64);
  return Uint8Array.from(bin, (c) => c.charCodeAt(0));
}
function base64urlEncode(bytes: Uint8Array): string {
  let bin = "";
  for (const x of bytes) bin += String.fromCharCode(x);
  return btoa(bin).replace(/\+/g, "-").replace(/\//g, "_").replace(/=+$/, "");
}

export function parseToken(text: string): ConnectToken {
  if (!text.startsWith("vwt1.")) throw new Error("token: a connect token starts with vwt1. (vwtoken prints one)");
  const raw = base64urlDecode(text.slice(5));
  const v = new DataView(raw.buffer);
  // magic, token id, client id, created, expires, the server's length: 45 bytes before the rest.
  if (raw.length < 45) throw new Error(`token: ${raw.length} bytes, too short for a connect token`);
  const magic = String.fromCharCode(...raw.subarray(0, 4));
  if (magic !== "VWT1") throw new Error("token: not a VWT1 token");
  let at = 4 + 16;
  const clientId = v.getBigUint64(at, true);
  at += 8 + 8 + 8;
  const serverLen = raw[at];
  at += 1 + serverLen;
  const userLen = raw[at];
  at += 1 + userLen;
  if (at + 64 > raw.length) throw new Error("token: truncated");
  const clientToServer = raw.slice(at, at + 32);
  const serverToClient = raw.slice(at + 32, at + 64);
  at += 64;
  if (at + 2 > raw.length) throw new Error("token: truncated");
  const privateLen = v.getUint16(at, true);
  at += 2;
  if (at + privateLen > raw.length) throw new Error("token: truncated");
  return { clientId, clientToServer, serverToClient, privatePart: base64urlEncode(raw.subarray(at, at + privateLen)) };
}

export { P };
