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
import { VelocityTracker, xrEyeTransform, xrInputs, xrOrigin as xrOriginOf, xrProjection, xrVelocity } from "./xr.js";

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
let grabbing: bigint | null = null, grabPending: bigint | null = null;
let grabSequence = 0; // the outstanding Grab's, so that its refusal lets go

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
// Metres between the hand's centre and the surface it reaches for: more than the hand's half
// diagonal (kHandHalf, 0.094 m), less than the grab reach (0.3 m).
const kHandStandoff = 0.15;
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
  // The hand stops short of the body, on the line from the eye: within the server's reach
  // (0.3 m of the body's bounding sphere) but not touching it. Reaching into it at the hand's
  // speed would knock it away before the Grab arrives (it did: the Grab came back OutOfReach).
  const local = new THREE.Vector3().copy(hit.point).applyMatrix4(camera.matrixWorldInverse);
  local.multiplyScalar(Math.max(0, 1 - kHandStandoff / local.length()));
  handTarget = [local.x, local.y, local.z];
  grabPending = hit.object.userData.modelId as bigint;
});
window.addEventListener("mouseup", (e) => {
  if (e.button !== 0) return;
  // The hand's velocity over its last 100 ms of frames by their timestamps (the last frame over
  // a fixed 1/60 s overstated it on a slow frame, and threw with the walk's speed after frames
  // stalled); zero when still, and the server then throws with its own estimate.
  if (grabbing !== null) session.release(P.Hand.Right, rightHandVelocity.velocity(performance.now() / 1000));
  grabbing = grabPending = null;
  handTarget = null;
});

const rightHandVelocity = new VelocityTracker();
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
  const goal = handTarget ? fromHead(handTarget) : restHand(1);
  const d = [0, 1, 2].map((i) => goal[i] - rightHand[i]);
  const len = Math.hypot(d[0], d[1], d[2]);
  const k = len > 8 * dt ? (8 * dt) / len : 1;
  rightHand = [0, 1, 2].map((i) => rightHand[i] + k * d[i]) as [number, number, number];
  rightHandVelocity.add(performance.now() / 1000, rightHand);
  if (grabPending !== null && grabbing === null && len < 0.05) {
    grabSequence = session.grab(P.Hand.Right, grabPending);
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
    reset: (entries) => {
      // A Redirect followed: the new server's world, drawn anew (its entity numbers are its own).
      for (const obj of objects.values()) scene.remove(obj);
      objects.clear();
      dynamicObjects.clear();
      waiting.clear();
      for (const e of entries) addEntry(e);
    },
    refused: (r) => {
      // The server says why, typed: a refused grab holds nothing (the hand goes back to rest).
      if (r.kind === P.CommandKind.Grab && r.sequence === grabSequence) {
        grabbing = grabPending = null;
        handTarget = null;
      }
      for (const h of Object.values(xrHands)) if (r.kind === P.CommandKind.Grab && r.sequence === h.seq) h.holding = null;
      lastRefusal = `${P.CommandKind[r.kind] ?? r.kind} refused: ${r.codeName}`;
      lastRefusalAt = performance.now();
    },
    correction: (h) => {
      ++corrections;
      headPos = [h.p[0], h.p[1], h.p[2]];
    },
  },
  new IndexedDbMeshes(),
);

let statusText = "starting";
let lastRefusal = "", lastRefusalAt = -Infinity;
let corrections = 0;
let joined = false;
const wsUrl = `${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`;
void session.connect(wsUrl, {
  name: params.get("name") ?? "web", token: params.get("token") ?? undefined, width, height, fovY,
});

// ---- stats: the status line and the JSON for tests ----
let lastStats = performance.now(), lastSnapshots = 0, lastBytes = 0, snapshotsPerSecond = 0, kbps = 0;
// Over the last second: frames per second, the mean time of a frame's update (drawWorld: sampling
// the interpolation buffer into the scene) and of its renderer.render call (the CPU side of the
// draw; the GPU's share shows in fps), and the mean decode time per snapshot.
let frames = 0, updateMs = 0, renderMs = 0, lastDecodeMs = 0;
let fps = 0, updateMean = 0, renderMean = 0, decodeMean = 0;
function stats(now: number) {
  ++frames;
  if (now - lastStats >= 1000) {
    const dt = (now - lastStats) / 1000;
    const snaps = session.snapshots - lastSnapshots;
    snapshotsPerSecond = snaps / dt;
    kbps = ((session.bytesIn - lastBytes) * 8) / 1000 / dt;
    fps = frames / dt;
    updateMean = updateMs / frames;
    renderMean = renderMs / frames;
    decodeMean = snaps > 0 ? (session.decodeMs - lastDecodeMs) / snaps : 0;
    frames = 0;
    updateMs = 0;
    renderMs = 0;
    lastDecodeMs = session.decodeMs;
    lastStats = now;
    lastSnapshots = session.snapshots;
    lastBytes = session.bytesIn;
  }
  let bodies = 0, avatars = 0;
  for (const [entity, o] of objects) {
    if (!o.visible) continue;
    ++bodies;
    if (isAvatarHead(session.entries.get(entity)?.name ?? "")) ++avatars; // others': ours is not drawn
  }
  const refused = [...session.refusedByCode.values()].reduce((a, b) => a + b, 0);
  const s = {
    connected: session.connected, snapshots: session.snapshots, bodies, avatars, rtt_ms: +session.rttMs.toFixed(2),
    kbps: +kbps.toFixed(1), refused, error: session.error || undefined,
    fps: +fps.toFixed(1), update_ms: +updateMean.toFixed(3), render_ms: +renderMean.toFixed(3),
    decode_ms: +decodeMean.toFixed(3),
  };
  statsEl.textContent = JSON.stringify(s);
  const recent = now - lastRefusalAt < 3000 ? ` · ${lastRefusal}` : "";
  statusEl.textContent = session.connected
    ? `connected · ${s.rtt_ms.toFixed(1)} ms RTT · ${snapshotsPerSecond.toFixed(0)} snapshots/s · ${s.kbps} kbit/s · ${bodies} bodies · ${avatars} others${recent}`
    : statusText;
}

// Another client's avatar head: the server names avatar parts "avatar_<client id>/<part>".
const isAvatarHead = (name: string) => /^avatar_\d+\/head$/.test(name);

// ---- the frame ----
let lastFrame = performance.now(), lastInput = 0;
// The render time: 2.5 ticks behind the server's clock.
const renderTimeUs = (serverNowUs: number) => serverNowUs - 2.5e6 / session.tickRate;

function drawWorld(serverNowUs: number) {
  const t = renderTimeUs(serverNowUs);
  for (const [entity, obj] of objects) {
    const pose = session.buffer.sample(entity, t);
    if (!pose) continue;
    obj.visible = true;
    place(obj, pose);
  }
}

function frame(now: number, xr?: XRFrame) {
  const dt = Math.min(0.1, (now - lastFrame) / 1000);
  lastFrame = now;
  if (xr && xrSession && joined) {
    xrFrame(xr, now);
    drawWorld(session.serverTimeUs());
    renderer.render(scene, camera);
    stats(now);
    return;
  }
  if (session.connected && !joined) {
    joined = true;
    const s = session.spawn;
    headPos = [s.p[0], s.p[1], s.p[2]];
    // The spawn's yaw (R_y's quaternion is (cos, 0, sin, 0) of half the angle), unless asked.
    yaw = params.has("yaw") ? Number(params.get("yaw")) : 2 * Math.atan2(s.q[2], s.q[0]);
    pitch = params.has("pitch") ? Number(params.get("pitch")) : 0;
    rightHand = restHand(1);
  }
  if (joined) step(dt);
  if (joined && now - lastInput >= 1000 / 60) {
    lastInput = now;
    const h = head();
    const q = h.q;
    session.sendInput(h, { q, p: restHand(-1) }, { q, p: rightHand });
  }
  const t0 = performance.now();
  drawWorld(session.serverTimeUs());
  // T_eye from the head pose: the camera's view matrix; its world matrix is the head pose.
  camera.matrixWorldInverse.fromArray(toColumnMajor(eyeTransform(head())));
  camera.matrixWorld.fromArray(toColumnMajor(poseMatrix(head())));
  const t1 = performance.now();
  renderer.render(scene, camera);
  updateMs += t1 - t0;
  renderMs += performance.now() - t1;
  stats(now);
}
renderer.setAnimationLoop(frame);

// ---- WebXR: immersive-vr when offered ----
// Head and both controllers go out as the desktop's Input (xr.ts maps the poses into the world);
// a trigger grabs the nearest dynamic body within the server's reach of that hand and releases
// it with the controller's velocity. Each eye is drawn with our matrices: T_eye from its
// XRView.transform, T_can its XRView.projectionMatrix (three.js's camera update is off).
let xrSession: XRSession | null = null;
let xrOrigin: Pose = { q: [1, 0, 0, 0], p: [0, 0, 0] };
const xrHands: Record<"left" | "right", { pose: Pose | null; grip: XRPose | null; holding: bigint | null; seq: number; v: VelocityTracker }> = {
  left: { pose: null, grip: null, holding: null, seq: 0, v: new VelocityTracker() },
  right: { pose: null, grip: null, holding: null, seq: 0, v: new VelocityTracker() },
};
const kGrabReach = 0.3; // AuthorityLimits::grab_reach (docs/PROTOCOL.md, section 13)
let lastThrow: [number, number, number] | null = null; // the last XR Release's velocity, world
let lastThrowAtUs = 0; // and when, on the server's clock
let lastViews: object[] = []; // the last XR frame's views: transform, projection, viewport

function xrSelect(source: XRInputSource, start: boolean) {
  const side = source.handedness === "left" ? "left" : source.handedness === "right" ? "right" : null;
  if (!side) return;
  const h = xrHands[side];
  const hand = side === "left" ? P.Hand.Left : P.Hand.Right;
  if (!start) {
    if (h.holding === null) return;
    const v = (h.grip && xrVelocity(xrOrigin, h.grip)) ?? h.v.velocity(performance.now() / 1000);
    session.release(hand, v);
    lastThrow = v;
    lastThrowAtUs = session.serverTimeUs();
    h.holding = null;
    return;
  }
  if (!h.pose) return;
  let best: { id: bigint; d: number } | null = null;
  for (const obj of dynamicObjects.values()) {
    const r = obj.geometry.boundingSphere?.radius ?? 0;
    const e = obj.matrix.elements;
    const d = Math.hypot(e[12] - h.pose.p[0], e[13] - h.pose.p[1], e[14] - h.pose.p[2]) - r;
    if (d <= kGrabReach && (!best || d < best.d)) best = { id: obj.userData.modelId as bigint, d };
  }
  if (!best) return;
  h.holding = best.id;
  h.seq = session.grab(hand, best.id);
}

// One XR frame: poses in, Input out, our matrices on three.js's per-eye cameras.
function xrFrame(frame: XRFrame, now: number) {
  const ref = renderer.xr.getReferenceSpace();
  if (!ref) return;
  const viewer = frame.getViewerPose(ref);
  if (!viewer) return;
  const grips: { left?: XRPose | null; right?: XRPose | null } = {};
  for (const source of frame.session.inputSources) {
    if (!source.gripSpace || (source.handedness !== "left" && source.handedness !== "right")) continue;
    grips[source.handedness] = frame.getPose(source.gripSpace, ref) ?? null;
  }
  const rest = { left: xrHands.left.pose ?? { q: head().q, p: restHand(-1) }, right: xrHands.right.pose ?? { q: head().q, p: rightHand } };
  const inp = xrInputs(xrOrigin, viewer, grips, rest);
  for (const side of ["left", "right"] as const) {
    xrHands[side].grip = grips[side] ?? null;
    xrHands[side].pose = inp[side];
    xrHands[side].v.add(now / 1000, inp[side].p);
  }
  headPos = inp.head.p;
  if (now - lastInput >= 1000 / 90) {
    lastInput = now;
    session.sendInput(inp.head, inp.left, inp.right);
  }
  const cameras = renderer.xr.getCamera().cameras;
  const layer = frame.session.renderState.baseLayer;
  lastViews = viewer.views.map((view) => {
    const vp = layer?.getViewport(view);
    const { position: p, orientation: o } = view.transform;
    return { transform: { position: { x: p.x, y: p.y, z: p.z }, orientation: { x: o.x, y: o.y, z: o.z, w: o.w } },
             projection: Array.from(view.projectionMatrix), viewport: vp ? [vp.x, vp.y, vp.width, vp.height] : null };
  });
  viewer.views.forEach((view, i) => {
    const cam = cameras[i];
    if (!cam) return;
    cam.matrixWorldInverse.fromArray(toColumnMajor(xrEyeTransform(xrOrigin, view.transform)));
    cam.matrixWorld.copy(cam.matrixWorldInverse).invert();
    cam.projectionMatrix.fromArray(toColumnMajor(xrProjection(view.projectionMatrix)));
    cam.projectionMatrixInverse.copy(cam.projectionMatrix).invert();
  });
  // The array camera (culling, lights) as the first eye; culling is off in XR (see enterXr).
  const xrCam = renderer.xr.getCamera();
  if (cameras[0]) {
    xrCam.matrixWorld.copy(cameras[0].matrixWorld);
    xrCam.matrixWorldInverse.copy(cameras[0].matrixWorldInverse);
    xrCam.projectionMatrix.copy(cameras[0].projectionMatrix);
  }
}

async function offerXr() {
  const xr = (navigator as Navigator & { xr?: XRSystem }).xr;
  if (!xr || !(await xr.isSessionSupported("immersive-vr").catch(() => false))) return;
  const button = document.getElementById("vw-xr") as HTMLButtonElement;
  button.hidden = false;
  button.onclick = async () => {
    const s = await xr.requestSession("immersive-vr", { optionalFeatures: ["local-floor"] });
    xrOrigin = xrOriginOf(head(), yaw);
    renderer.xr.enabled = true;
    renderer.xr.cameraAutoUpdate = false; // our matrices, per eye (xrFrame)
    renderer.xr.setReferenceSpaceType("local-floor");
    await renderer.xr.setSession(s);
    xrSession = s;
    for (const o of objects.values()) o.frustumCulled = false;
    s.addEventListener("selectstart", (e) => xrSelect(e.inputSource, true));
    s.addEventListener("selectend", (e) => xrSelect(e.inputSource, false));
    s.addEventListener("end", () => {
      renderer.xr.enabled = false;
      xrSession = null;
      for (const o of objects.values()) o.frustumCulled = true;
      xrHands.left.pose = xrHands.right.pose = null;
    });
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
  // Where a named model was at server time tUs (microseconds), from the snapshots the page holds.
  sampleAt(name: string, tUs: number): number[] | null {
    for (const [entity, entry] of session.entries) {
      if (entry.name === name) return session.buffer.sample(entity, tUs)?.p ?? null;
    }
    return null;
  },
  serverTimeUs: () => session.serverTimeUs(),
  timeDilation: () => session.timeDilation,
  holding: () => {
    const h = grabbing ?? xrHands.right.holding ?? xrHands.left.holding;
    return h === null ? null : h.toString();
  },
  corrections: () => corrections,
  refusals: () => JSON.stringify(Object.fromEntries(session.refusedByCode)),
  // The server's pose of this page's own avatar part (0 head, 1 left hand, 2 right hand), as its
  // snapshots carry it (the page does not draw its own avatar).
  own(part: number): Pose | null {
    for (const [entity, entry] of session.entries) {
      if (entry.modelId === session.avatar[part]) return session.buffer.sample(entity, renderTimeUs(session.serverTimeUs())) ?? null;
    }
    return null;
  },
  // Redirects followed (a crossing into another region's server), and why the last one failed.
  redirects: () => session.redirects,
  redirectFailure: () => session.redirectFailure,
  // WebXR: whether a session runs, where its floor space sits in the world, and each hand's
  // world pose as the page sends it.
  xr: () => xrSession !== null,
  xrOrigin: () => xrOrigin,
  xrHand: (side: "left" | "right") => xrHands[side].pose,
  lastThrow: () => lastThrow,
  lastThrowAtUs: () => lastThrowAtUs,
  xrViews: () => lastViews,
};
