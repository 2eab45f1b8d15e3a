// The page in a real browser (Debian's chromium, headless, software WebGL through SwiftShader),
// joining a real vwserver on loopback over its WebSocket: the stats show snapshots arriving at the
// tick rate (a body keeps moving: the server runs --no-interest so every tick is sent), and a
// screenshot has the red box at the pixel the client's own chain predicts and the floor in the
// lower rows (the C++ render test's check). Exit 77 (CTest: skipped) only when chromium is absent.
import { PNG } from "./png.mjs";
import { Checks, chromiumOrSkip, dist, env, freePort, grabAndCarry, launch, openPage, positionOf, sleep, startServer, stats, stopAll, until } from "./harness.mjs";

const chromium = chromiumOrSkip("web_browser");
const [vwserver, webRoot, world] = env("VWSERVER", "VW_WEB_ROOT", "VW_TEST_WORLD");
const { symmetricFrustum, pixelOf, yawPitch } = await import("./dist/lib.mjs");
const t = new Checks();
const check = t.check.bind(t);

const httpPort = await freePort();
await startServer(vwserver, ["--world", world, "--tcp-port", "0", "--udp-port", "0", "--web-root", webRoot, "--no-db",
  "--no-interest"], httpPort);
const deadline = setTimeout(() => { console.error("browser.mjs: over 150 s, giving up"); stopAll(); process.exit(1); }, 150000);

const W = 640, H = 360;
const browser = await launch(chromium, W, H);
try {
  // Eye at the world's spawn (0, 1.6, 3), looking at the red box at (0, 1, 0).
  const pitch = Math.atan2(-0.6, 3);
  const page = await openPage(browser, t, `http://127.0.0.1:${httpPort}/?yaw=0&pitch=${pitch}&fov=70`, W, H);
  const s = await until(async () => { const v = await stats(page); return v.connected && v.snapshots > 0 ? v : null; }, 10000);
  check(s !== null, `the page joined (${JSON.stringify(s ?? (await stats(page)))})`);
  await sleep(1000);
  // The server's tick pumps over the same window (/metrics): each sends the page one snapshot
  // (a body keeps moving). On a loaded machine the server itself may tick slower than 60 Hz
  // (late ticks caught up in one pump, or time dilation), so the page is held to the rate the
  // server actually sent at, and that rate is printed beside the 60 Hz it aims for.
  const pumps = async () => {
    const text = await (await fetch(`http://127.0.0.1:${httpPort}/metrics`)).text();
    return Number(/^vw_pumps_total (\d+)/m.exec(text)?.[1] ?? NaN);
  };
  const a = await stats(page), pa = await pumps(), ta = Date.now();
  await sleep(3000);
  const b = await stats(page), pb = await pumps(), tb = Date.now();
  const secs = (tb - ta) / 1000;
  const rate = (b.snapshots - a.snapshots) / secs, serverRate = (pb - pa) / secs;
  console.log(`snapshots: ${rate.toFixed(1)}/s received, the server's tick pumps ${serverRate.toFixed(1)}/s (60 Hz ticks); stats ${JSON.stringify(b)}`);
  check(serverRate > 20, `the server ticks (${serverRate.toFixed(1)} pumps/s of 60)`);
  check(rate >= 0.75 * serverRate && rate < 70,
        `snapshots arrive at the server's tick rate (${rate.toFixed(1)}/s of ${serverRate.toFixed(1)} pumps/s)`);
  check(b.bodies === 9, `9 bodies drawn (${b.bodies})`);
  check(b.avatars === 0, `no other avatars (${b.avatars})`);
  check(b.rtt_ms > 0 && b.rtt_ms < 500, `an RTT was measured (${b.rtt_ms} ms)`);
  check(b.kbps > 0, `kbit/s counted (${b.kbps})`);

  const png = PNG.decode(await page.screenshot({ type: "png" }));
  const px = (x, y) => png.pixel(Math.round(x), Math.round(y));
  const fr = symmetricFrustum((70 * Math.PI) / 180, W / H, 0.05, 200);
  const head = { q: yawPitch(0, pitch), p: [0, 1.6, 3] };
  const [bx, by] = pixelOf(head, fr, W, H, [0, 1, 0]);
  const red = ([r, g, bl]) => r > 120 && r > 2.5 * g && r > 2.5 * bl;
  const centre = px(bx, by);
  check(red(centre), `the red box at the predicted pixel (${bx.toFixed(1)}, ${by.toFixed(1)}): rgb ${centre.slice(0, 3)}`);
  // Its edges: the box is 0.3 m wide; 0.25 m off its centre is not red any more.
  const [ox] = pixelOf(head, fr, W, H, [0.3, 1, 0]);
  check(!red(px(ox, by)), `beside the box is not red (${px(ox, by).slice(0, 3)} at x ${ox.toFixed(1)})`);
  // The floor (green, #6ea05a) fills the lower rows.
  let floor = 0, total = 0;
  for (let y = H - 40; y < H; y += 4) for (let x = 0; x < W; x += 8) {
    const [r, g, bl] = png.pixel(x, y);
    ++total;
    if (g > r && g > bl) ++floor;
  }
  check(floor / total > 0.95, `the floor in the lower rows (${((100 * floor) / total).toFixed(1)}% green)`);
  const sky = png.pixel(W / 2, 2);
  check(!(sky[1] > sky[0] && sky[1] > sky[2]), `the top row is not floor (${sky.slice(0, 3)})`);

  // A second page turns right to the yellow ball on its plate (1, 1.151, 3), grabs it and walks
  // back with it: the server moved it (its drawn position, from snapshots, is off the plate).
  const ballAt = [1, 1.151, 3];
  const gp = Math.atan2(ballAt[1] - 1.6, 1);
  const page2 = await openPage(browser, t, `http://127.0.0.1:${httpPort}/?yaw=${-Math.PI / 2}&pitch=${gp}&fov=70&name=grabber`, W, H);
  const pixel = pixelOf({ q: yawPitch(-Math.PI / 2, gp), p: [0, 1.6, 3] }, fr, W, H, ballAt);
  const { after, moved, released } = await grabAndCarry(page2, t, { pixel, ballAt });
  check(moved > 0.3, `carrying moved the ball on the server (${moved.toFixed(2)} m)`);
  // Let go by a page standing still, the ball drops (1 m to the floor) and stays about where it
  // fell: it is not thrown (a Release judged with the hand's return to rest threw it 7 m).
  const drift = Math.hypot(after[0] - released[0], after[2] - released[2]);
  check(drift < 0.5, `the ball let go by a still hand drops, not thrown (${drift.toFixed(2)} m from where it was let go)`);
  // The first page (in front again: a background tab draws no frames) sees the ball moved too:
  // the grab went through the server to everyone.
  await page.bringToFront();
  await sleep(1000);
  const seen = await positionOf(page, "grab_ball");
  console.log(`the other page draws the ball at ${seen.map((x) => x.toFixed(3))}`);
  check(dist(seen, ballAt) > 0.3, `the other page sees it moved (${dist(seen, ballAt).toFixed(2)} m from its plate)`);
} finally {
  await browser.close();
  stopAll();
  clearTimeout(deadline);
}
t.finish("web_browser");
