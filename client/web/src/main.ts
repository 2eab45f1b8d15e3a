// The page: joins the server that served it (its /ws), draws the world with three.js from the
// client's own matrices (view.ts: T_eye from the head pose, T_can from the canvas), walks and
// looks with mouse and keyboard, grabs with the mouse, and enters WebXR immersive-vr when the
// browser offers it. Stats for people (the status line) and tests (<pre id="vw-stats">).
import * as THREE from "three";
import type { Pose } from "./codec.js";
import { IndexedDbMeshes } from "./meshcache.js";
import { P } from "./protocol.js";
import { Session, type Entry, type Mesh } from "./session.js";
import { canonical, eyeTransform, poseMatrix, symmetricFrustum, toColumnMajor, yawPitch } from "./view.js";

const params = new URLSearchParams(location.search);
const statusEl = document.getElementById("vw-status")!;
const statsEl = document.getElementById("vw-stats")!;
const canvas = document.getElementById("vw-canvas") as HTMLCanvasElement;
const fovY = (Number(params.get("fov") ?? 70) * Math.PI) / 180;
const near = 0.05, far = 200;

const renderer = new THREE.WebGLRenderer({ canvas, antialias: false, preserveDrawingBuffer: true });
renderer.setPixelRatio(1); // one canvas pixel per CSS pixel: the chain's T_vp counts these
const scene = new THREE.Scene();
scene.background = new THREE.Color(0x9ec9f0);
scene.add(new THREE.HemisphereLight(0xffffff, 0x606060, 1.6));
const sun = new THREE.DirectionalLight(0xffffff, 1.2);
sun.position.set(0.3, 1, 0.4);
scene.add(sun);

// The camera's matrices are ours: three.js must not derive them.
const camera = new THREE.PerspectiveCamera();
camera.matrixAutoUpdate = false;
camera.matrixWorldAutoUpdate = false;

let width = 0, height = 0;
function resize() {
  width = Math.max(1, canvas.clientWidth);
  height = Math.max(1, canvas.clientHeight);
  renderer.setSize(width, height, false);
  const fr = symmetricFrustum(fovY, width / height, near, far);
  camera.projectionMatrix.fromArray(toColumnMajor(canonical(fr, "opengl")));
  camera.projectionMatrixInverse.copy(camera.projectionMatrix).invert();
}
window.addEventListener("resize", resize);
resize();

// ---- the head, the hands, walking and looking ----
let yaw = 0, pitch = 0;
let headPos: [number, number, number] = [0, 1.6, 0];
const keys = new Set<string>();
// Where the right hand reaches, in the head's frame (so a held body comes along as one walks).
let handTarget: [number, number, number] | null = null;
let rightHand: [number, number, number] = [0, 0, 0];
let rightHandPrev: [number, number, number] = [0, 0, 0];
let grabbing: bigint | null = null, grabPending: bigint | null = null;

const head = (): Pose => ({ q: yawPitch(yaw, pitch), p: headPos });
// A point given in the head's frame, in the world.
function fromHead(local: [number, number, number]): [number, number, number] {
  const m = poseMatrix(head());
  return [0, 1, 2].map((i) => m[4 * i] * local[0] + m[4 * i + 1] * local[1] + m[4 * i + 2] * local[2] + m[4 * i + 3]) as [number, number, number];
}
const restHand = (side: number) => fromHead([0.2 * side, -0.35, -0.3]);

window.addEventListener("keydown", (e) => keys.add(e.code));
window.addEventListener("keyup", (e) => keys.delete(e.code));
canvas.addEventListener("mousemove", (e) => {
  if (document.pointerLockElement !== canvas && !(e.buttons & 4)) return;
  yaw -= e.movementX * 0.003;
  pitch = Math.max(-1.4, Math.min(1.4, pitch - e.movementY * 0.003));
});
canvas.addEventListener("dblclick", () => canvas.requestPointerLock?.());

const raycaster = new THREE.Raycaster();
canvas.addEventListener("mousedown", (e) => {
  if (e.button !== 0) return;
  const locked = document.pointerLockElement === canvas;
  const ndc = locked ? new THREE.Vector2(0, 0)
    : new THREE.Vector2((e.offsetX / width) * 2 - 1, 1 - (e.offsetY / height) * 2);
  raycaster.setFromCamera(ndc, camera);
  raycaster.ray.origin.set(...headPos);
  const hits = raycaster.intersectObjects([...dynamicObjects.values()], false);
  const hit = hits.find((h) => h.distance < 1.4);
  if (!hit) return;
  const local = new THREE.Vector3().copy(hit.point).applyMatrix4(camera.matrixWorldInverse);
  handTarget = [local.x, local.y, local.z];
  grabPending = hit.object.userData.modelId as bigint;
});
window.addEventListener("mouseup", (e) => {
  if (e.button !== 0) return;
  const dt = 1 / 60;
  const v: [number, number, number] = [0, 1, 2].map((i) => (rightHand[i] - rightHandPrev[i]) / dt) as [number, number, number];
  if (grabbing !== null) session.release(P.Hand.Right, v);
  grabbing = grabPending = null;
  handTarget = null;
});

function step(dt: number) {
  const speed = keys.has("ShiftLeft") ? 3 : 1.5;
  const f = (keys.has("KeyW") || keys.has("ArrowUp") ? 1 : 0) - (keys.has("KeyS") || keys.has("ArrowDown") ? 1 : 0);
  const s = (keys.has("KeyD") ? 1 : 0) - (keys.has("KeyA") ? 1 : 0);
  if (keys.has("ArrowLeft")) yaw += 1.5 * dt;
  if (keys.has("ArrowRight")) yaw -= 1.5 * dt;
  // Forward is -z turned by the yaw; right is +x turned by it.
  headPos = [headPos[0] + dt * speed * (-Math.sin(yaw) * f + Math.cos(yaw) * s), headPos[1],
             headPos[2] + dt * speed * (-Math.cos(yaw) * f - Math.sin(yaw) * s)];
  // The hand moves towards its target at most 8 m/s (the server allows 20).
  rightHandPrev = rightHand;
  const goal = handTarget ? fromHead(handTarget) : restHand(1);
  const d = [0, 1, 2].map((i) => goal[i] - rightHand[i]);
  const len = Math.hypot(d[0], d[1], d[2]);
  const k = len > 8 * dt ? (8 * dt) / len : 1;
  rightHand = [0, 1, 2].map((i) => rightHand[i] + k * d[i]) as [number, number, number];
  if (grabPending !== null && grabbing === null && len < 0.05) {
    session.grab(P.Hand.Right, grabPending);
    grabbing = grabPending;
  }
}

// ---- the world's models ----
const geometries = new Map<bigint, THREE.BufferGeometry>();
const objects = new Map<number, THREE.Mesh>(); // by entity
const dynamicObjects = new Map<number, THREE.Mesh>();
const waiting = new Map<bigint, Entry[]>();

function colourOf(rgba: number): THREE.Color {
  // 0xRRGGBBAA: red in the top byte (docs/PROTOCOL.md).
  return new THREE.Color(((rgba >>> 24) & 255) / 255, ((rgba >>> 16) & 255) / 255, ((rgba >>> 8) & 255) / 255).convertSRGBToLinear();
}

function place(obj: THREE.Object3D, pose: Pose) {
  obj.matrix.fromArray(toColumnMajor(poseMatrix(pose)));
  obj.matrixWorld.copy(obj.matrix);
}

function addEntry(e: Entry) {
  if (session.isOwn(e)) return; // our own avatar: we are the camera
  const geometry = geometries.get(e.meshHash);
  if (!geometry) {
    const list = waiting.get(e.meshHash) ?? [];
    list.push(e);
    waiting.set(e.meshHash, list);
    return;
  }
  const old = objects.get(e.entity);
  if (old) scene.remove(old);
  const mesh = new THREE.Mesh(geometry, new THREE.MeshLambertMaterial({ color: colourOf(e.color) }));
  mesh.matrixAutoUpdate = false;
  mesh.matrixWorldAutoUpdate = false;
  mesh.userData.modelId = e.modelId;
  mesh.visible = !e.streamedOnly;
  place(mesh, e.pose);
  objects.set(e.entity, mesh);
  if (e.kind === P.ModelKind.Dynamic) dynamicObjects.set(e.entity, mesh);
  scene.add(mesh);
}

function onMesh(m: Mesh) {
  const g = new THREE.BufferGeometry();
  g.setAttribute("position", new THREE.BufferAttribute(m.vertices, 3));
  g.setIndex(new THREE.BufferAttribute(m.indices, 1));
  g.computeVertexNormals();
  g.computeBoundingSphere();
  geometries.set(m.hash, g);
  for (const e of waiting.get(m.hash) ?? []) if (session.entries.get(e.entity) === e) addEntry(e);
  waiting.delete(m.hash);
}

const session = new Session(
  {
    status: (t) => (statusText = t),
    catalogue: (added, removed) => {
      for (const [entity, obj] of objects) {
        if (removed.includes(obj.userData.modelId as bigint)) {
          scene.remove(obj);
          objects.delete(entity);
          dynamicObjects.delete(entity);
        }
      }
      for (const e of added) addEntry(e);
    },
    mesh: onMesh,
    correction: (h) => {
      ++corrections;
      headPos = [h.p[0], h.p[1], h.p[2]];
    },
  },
  new IndexedDbMeshes(),
);

let statusText = "starting";
let corrections = 0;
let joined = false;
const wsUrl = `${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`;
void session.connect(wsUrl, {
  name: params.get("name") ?? "web", token: params.get("token") ?? undefined, width, height, fovY,
});

// ---- stats: the status line and the JSON for tests ----
let lastStats = performance.now(), lastSnapshots = 0, lastBytes = 0, snapshotsPerSecond = 0, kbps = 0;
function stats(now: number) {
  if (now - lastStats >= 1000) {
    const dt = (now - lastStats) / 1000;
    snapshotsPerSecond = (session.snapshots - lastSnapshots) / dt;
    kbps = ((session.bytesIn - lastBytes) * 8) / 1000 / dt;
    lastStats = now;
    lastSnapshots = session.snapshots;
    lastBytes = session.bytesIn;
  }
  let bodies = 0;
  for (const o of objects.values()) if (o.visible) ++bodies;
  const s = { connected: session.connected, snapshots: session.snapshots, bodies, rtt_ms: +session.rttMs.toFixed(2), kbps: +kbps.toFixed(1) };
  statsEl.textContent = JSON.stringify(s);
  statusEl.textContent = session.connected
    ? `connected · ${s.rtt_ms.toFixed(1)} ms RTT · ${snapshotsPerSecond.toFixed(0)} snapshots/s · ${s.kbps} kbit/s · ${bodies} bodies`
    : statusText;
}

// ---- the frame ----
let lastFrame = performance.now(), lastInput = 0;
function drawWorld(serverNowUs: number) {
  const t = serverNowUs - 2.5e6 / session.tickRate / 1; // render 2.5 ticks behind the server
  for (const [entity, obj] of objects) {
    const pose = session.buffer.sample(entity, t);
    if (!pose) continue;
    obj.visible = true;
    place(obj, pose);
  }
}

function frame(now: number) {
  const dt = Math.min(0.1, (now - lastFrame) / 1000);
  lastFrame = now;
  if (session.connected && !joined) {
    joined = true;
    const s = session.spawn;
    headPos = [s.p[0], s.p[1], s.p[2]];
    // The spawn's yaw (R_y's quaternion is (cos, 0, sin, 0) of half the angle), unless asked.
    yaw = params.has("yaw") ? Number(params.get("yaw")) : 2 * Math.atan2(s.q[2], s.q[0]);
    pitch = params.has("pitch") ? Number(params.get("pitch")) : 0;
    rightHand = rightHandPrev = restHand(1);
  }
  if (joined) step(dt);
  if (joined && now - lastInput >= 1000 / 60) {
    lastInput = now;
    const h = head();
    const q = h.q;
    session.sendInput(h, { q, p: restHand(-1) }, { q, p: rightHand });
  }
  drawWorld(session.serverTimeUs());
  // T_eye from the head pose: the camera's view matrix; its world matrix is the head pose.
  camera.matrixWorldInverse.fromArray(toColumnMajor(eyeTransform(head())));
  camera.matrixWorld.fromArray(toColumnMajor(poseMatrix(head())));
  renderer.render(scene, camera);
  stats(now);
}
renderer.setAnimationLoop(frame);

// ---- WebXR: immersive-vr when offered ----
async function offerXr() {
  const xr = (navigator as Navigator & { xr?: XRSystem }).xr;
  if (!xr || !(await xr.isSessionSupported("immersive-vr").catch(() => false))) return;
  const button = document.getElementById("vw-xr") as HTMLButtonElement;
  button.hidden = false;
  button.onclick = async () => {
    const xrSession = await xr.requestSession("immersive-vr", { optionalFeatures: ["local-floor"] });
    renderer.xr.enabled = true;
    renderer.xr.setReferenceSpaceType("local-floor");
    await renderer.xr.setSession(xrSession);
    xrSession.addEventListener("end", () => (renderer.xr.enabled = false));
  };
}
void offerXr();
window.addEventListener("beforeunload", () => session.close());

// For people at the console and for tests: where a named model is drawn, and what the hand holds.
(window as unknown as { vwWorld: object }).vwWorld = {
  positionOf(name: string): number[] | null {
    for (const [entity, obj] of objects) {
      if (session.entries.get(entity)?.name === name) return [obj.matrix.elements[12], obj.matrix.elements[13], obj.matrix.elements[14]];
    }
    return null;
  },
  holding: () => (grabbing === null ? null : grabbing.toString()),
  corrections: () => corrections,
};
