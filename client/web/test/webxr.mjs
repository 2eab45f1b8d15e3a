// The page's WebXR path in a real browser with an emulated headset: Meta's Immersive Web
// Emulation Runtime (npm `iwer`, a Quest 3 with two Touch controllers) is installed as
// navigator.xr before the page runs (headless chromium has no immersive-vr of its own). The page
// offers "Enter VR", enters an immersive-vr session on the real vwserver, and from then on its
// XR frame loop sends the headset and controllers as Inputs: the server's own copy of the
// avatar (from the page's snapshots) follows the headset, placed by the page's floor-space
// origin; a trigger grabs the yellow ball, carrying moves it on the server, and letting go in a
// swing throws it along the swing. Exit 77 (CTest: skipped) only when chromium is absent.
import { readFileSync } from "node:fs";
import { dirname, join } from "node:path";
import { fileURLToPath } from "node:url";
import { PNG } from "./png.mjs";
import { Checks, chromiumOrSkip, dist, env, freePort, launch, openPage, positionOf, settled, sleep, startServer, stats, stopAll, until } from "./harness.mjs";

const chromium = chromiumOrSkip("web_xr");
const [vwserver, webRoot, world] = env("VWSERVER", "VW_WEB_ROOT", "VW_TEST_WORLD");
const here = dirname(fileURLToPath(import.meta.url));
const emulator = readFileSync(join(here, "dist/xr_emulator.js"), "utf8");
const { apply, compose, inverse, mul, rotate, xrEyeTransform, xrProjection } = await import("./dist/lib.mjs");
const t = new Checks();
const check = t.check.bind(t);

const httpPort = await freePort();
await startServer(vwserver, ["--world", world, "--tcp-port", "0", "--udp-port", "0", "--web-root", webRoot, "--no-db"], httpPort);
const deadline = setTimeout(() => { console.error("webxr.mjs: over 130 s, giving up"); stopAll(); process.exit(1); }, 130000);

const W = 640, H = 360;
const browser = await launch(chromium, W, H);
const fmt = (p) => (p ? p.map((x) => x.toFixed(3)).join(", ") : "none");
try {
  // At the spawn (0, 1.6, 3), turned to the yellow ball on its plate (1, 1.151, 3).
  const page = await openPage(browser, t, `http://127.0.0.1:${httpPort}/?yaw=${-Math.PI / 2}&name=headset`, W, H, emulator);
  const world = (f, ...a) => page.evaluate(f, ...a);
  const joined = await until(async () => { const v = await stats(page); return v.connected && v.snapshots > 0; }, 10000);
  check(joined, "the page joined");
  const offered = await until(() => world(() => !document.getElementById("vw-xr").hidden), 5000);
  check(offered, "the page offers Enter VR (the emulated headset supports immersive-vr)");
  await page.click("#vw-xr");
  const entered = await until(() => world(() => window.vwWorld.xr()), 10000);
  check(entered, "an immersive-vr session started");
  // Each eye drawn with its own view's matrices: the emulator presents the two eyes side by
  // side in the canvas; the floor (green) fills the lower rows of both halves.
  await sleep(500);
  const png = PNG.decode(await page.screenshot({ type: "png" }));
  const floorShare = (x0, x1) => {
    let floor = 0, total = 0;
    for (let y = H - 40; y < H; y += 4) for (let x = x0; x < x1; x += 8) {
      const [r, g, b] = png.pixel(x, y);
      ++total;
      if (g > r && g > b) ++floor;
    }
    return floor / total;
  };
  const left = floorShare(0, W / 2), right = floorShare(W / 2, W);
  check(left > 0.8 && right > 0.8, `both eyes drawn: floor in the lower rows of each half (${(100 * left).toFixed(0)} %, ${(100 * right).toFixed(0)} %)`);
  const origin = await world(() => window.vwWorld.xrOrigin());
  // The yellow ball on its plate, in each eye, at the pixel its view's T_eye (from the view's
  // transform) and T_can (its projectionMatrix) put it, inside that eye's viewport.
  const views = await world(() => window.vwWorld.xrViews());
  check(views.length === 2, `two views (${views.length})`);
  const yellow = ([r, g, b]) => r > 100 && g > 80 && r > g && b < 0.5 * g;
  views.forEach((v, i) => {
    const c = apply(mul(xrProjection(v.projection), xrEyeTransform(origin, v.transform)), [1, 1.151, 3]);
    const [vx, vy, vw, vh] = v.viewport;
    const x = vx + ((c[0] / c[3] + 1) / 2) * vw, y = H - (vy + ((c[1] / c[3] + 1) / 2) * vh);
    const px = png.pixel(Math.round(x), Math.round(y));
    check(x >= vx && x < vx + vw && yellow(px),
          `eye ${i}: the ball at the pixel its view predicts (${x.toFixed(1)}, ${y.toFixed(1)} in viewport ${v.viewport}): rgb ${px.slice(0, 3)}`);
  });
  const toWorld = (local) => compose(origin, { q: [1, 0, 0, 0], p: local }).p;
  const toLocal = (p) => { const inv = inverse(origin); const r = rotate(inv.q, p); return [r[0] + inv.p[0], r[1] + inv.p[1], r[2] + inv.p[2]]; };
  const device = (part) => world((x) => window.vwXrDevice.position(x), part);
  const move = (part, to, ms, release = null) => world((x, p, d, r) => window.vwXrDevice.move(x, p, d, r), part, to, ms, release);
  // The server's copy of the head follows the headset, in the world through the page's origin.
  const serverHead = async () => (await world(() => window.vwWorld.own(0)))?.p ?? null;
  const headAt = async (want) => until(async () => { const h = await serverHead(); return h && dist(h, want) < 0.03 ? h : null; }, 5000);
  const h0 = toWorld(await device("head"));
  check(Math.abs(h0[1] - 1.6) < 0.2 && Math.hypot(h0[0], h0[2] - 3) < 0.5,
        `the floor space is placed at the spawn (headset ${fmt(await device("head"))} is ${fmt(h0)} in the world)`);
  let got = await headAt(h0);
  check(got, `the server's head is at the headset's world pose (${fmt(got ?? await serverHead())}, want ${fmt(h0)})`);
  const d0 = await device("head");
  await move("head", [d0[0] + 0.3, d0[1] - 0.2, d0[2]], 600);
  const h1 = toWorld(await device("head"));
  got = await headAt(h1);
  check(got, `a headset moved 0.36 m moves the server's head there (${fmt(got ?? await serverHead())}, want ${fmt(h1)})`);

  // The right controller over the ball (from above, so it never sweeps through it), 0.3 m from
  // its centre: within the grab reach of its surface, not touching it.
  const ballAt = [1, 1.151, 3];
  const ball0 = await until(() => positionOf(page, "grab_ball"), 5000);
  check(ball0 && dist(ball0, ballAt) < 0.05, `the ball rests on its plate (${fmt(ball0)})`);
  await move("right", toLocal([ballAt[0] - 0.1, ballAt[1] + 0.6, ballAt[2]]), 500);
  await sleep(200);
  // The grip pose the page sends sits a few cm off the emulator's controller position (the
  // controller's own grip offset), so the check is on motion: the controller moved by d in the
  // floor space moves the page's hand by the origin's rotation of d in the world.
  const handAbove = (await world(() => window.vwWorld.xrHand("right"))).p;
  const c0 = await device("right");
  await move("right", toLocal([ballAt[0], ballAt[1] + 0.3, ballAt[2]]), 400);
  await sleep(300);
  const c1 = await device("right");
  const hand = (await world(() => window.vwWorld.xrHand("right"))).p;
  const want = rotate(origin.q, [c1[0] - c0[0], c1[1] - c0[1], c1[2] - c0[2]]);
  const moved = [hand[0] - handAbove[0], hand[1] - handAbove[1], hand[2] - handAbove[2]];
  check(dist(moved, want) < 0.005,
        `the page's hand moves as the controller turned into the world (${fmt(moved)}, want ${fmt(want)})`);
  await world(() => window.vwXrDevice.trigger("right", 1));
  const held = await until(() => world(() => window.vwWorld.holding()), 3000);
  await sleep(500);
  const s1 = await stats(page);
  check(held && (await world(() => window.vwWorld.holding())) && s1.refused === 0,
        `the trigger grabbed the ball (holding ${held}, ${s1.refused} commands refused)`);
  // Carry it up and back towards the head, then swing it sideways (+z in the world) at about
  // 2 m/s and let go during the swing.
  await move("right", toLocal([ballAt[0] - 0.4, ballAt[1] + 0.5, ballAt[2] - 0.3]), 800);
  await sleep(300);
  const carried = await positionOf(page, "grab_ball");
  check(carried && dist(carried, ballAt) > 0.4, `carrying moved the ball on the server (${fmt(carried)})`);
  await move("right", toLocal([ballAt[0] - 0.4, ballAt[1] + 0.5, ballAt[2] + 0.5]), 400, 250);
  // Its speed in flight, from the page's snapshots at 100 and 250 ms after the page let go, on
  // the server's clock (in the air: let go 1.5 m over the floor, it falls for about 0.55 s).
  const tr = await world(() => window.vwWorld.lastThrowAtUs());
  await until(async () => (await world(() => window.vwWorld.serverTimeUs())) > tr + 400000, 5000);
  const [f0, f1] = await world((t) => [window.vwWorld.sampleAt("grab_ball", t + 100000), window.vwWorld.sampleAt("grab_ball", t + 250000)], tr);
  const vz = (f1[2] - f0[2]) / 0.15;
  const sent = await world(() => window.vwWorld.lastThrow());
  // Server time is wall time; an overloaded server slows its world by this factor (the ball flies
  // slower in wall time by as much).
  const dilation = await world(() => window.vwWorld.timeDilation());
  // The page throws with the controller's motion over its last 100 ms of frames: the emulated
  // swing is 2 m/s, seen in few, uneven frames on a loaded machine, so the sent velocity is held
  // to the swing's direction and a broad range, and the ball's flight to what was sent.
  check(sent && sent[2] > 1 && sent[2] < 5 && Math.hypot(sent[0], sent[1]) < 0.35 * sent[2],
        `the release sent the swing's velocity (${fmt(sent)} m/s; the swing: 2 m/s along +z)`);
  check(sent && f0[1] > 0.3 && f1[1] > 0.3 && Math.abs(vz - dilation * sent[2]) < 0.2 * dilation * sent[2],
        `the ball flies at the thrown speed (${vz.toFixed(2)} m/s along +z of wall time, ${sent?.[2].toFixed(2)} sent, ` +
        `time dilation ${dilation.toFixed(2)}; heights ${f0[1].toFixed(2)}, ${f1[1].toFixed(2)})`);
  const releasedAt = f1;
  const after = await settled(page, "grab_ball");
  const s2 = await stats(page);
  console.log(`xr throw: ball let go near ${fmt(releasedAt)}, came to rest at ${fmt(after)}; ` +
              `${await world(() => window.vwWorld.corrections())} corrections, ${s2.refused} refused`);
  check((await world(() => window.vwWorld.holding())) === null, "the trigger let go");
  check(after[2] - carried[2] > 0.6 && dist(after, carried) < 8,
        `the ball flew along the swing (+z ${(after[2] - carried[2]).toFixed(2)} m from where the swing began)`);
  check((await world(() => window.vwWorld.corrections())) === 0, "no input of the headset was corrected");
} finally {
  clearTimeout(deadline);
  await browser.close();
  stopAll();
}
t.finish("web_xr");
