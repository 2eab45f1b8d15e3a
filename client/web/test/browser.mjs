// The page in a real browser (Debian's chromium, headless, software WebGL through SwiftShader),
// joining a real vwserver on loopback over its WebSocket: the stats show snapshots arriving at the
// tick rate (a body keeps moving: the server runs --no-interest so every tick is sent), and a
// screenshot has the red box at the pixel the client's own chain predicts and the floor in the
// lower rows (the C++ render test's check). Exit 77 (CTest: skipped) only when chromium is absent.
import { spawn } from "node:child_process";
import { existsSync } from "node:fs";
import { createServer } from "node:net";
import { PNG } from "./png.mjs";

const chromium = process.env.CHROMIUM ?? ["/usr/bin/chromium", "/usr/bin/chromium-browser"].find(existsSync);
if (!chromium) {
  console.error("\n*** web_browser SKIPPED: no chromium (apt-get install chromium, or set CHROMIUM=path);");
  console.error("*** scripts/setup.sh test installs it so that CI runs this test. ***\n");
  process.exit(77);
}
const puppeteer = (await import("puppeteer-core")).default;
const vwserver = process.env.VWSERVER, webRoot = process.env.VW_WEB_ROOT, world = process.env.VW_TEST_WORLD;
if (!vwserver || !webRoot || !world) {
  console.error("browser.mjs: set VWSERVER, VW_WEB_ROOT and VW_TEST_WORLD (ctest does)");
  process.exit(2);
}
const { symmetricFrustum, pixelOf, yawPitch } = await import("./dist/lib.mjs");

const freePort = () => new Promise((resolve) => {
  const s = createServer().listen(0, "127.0.0.1", () => {
    const { port } = s.address();
    s.close(() => resolve(port));
  });
});
const sleep = (ms) => new Promise((r) => setTimeout(r, ms));
const t0 = Date.now();
let failures = 0;
function check(ok, what) {
  console.log(`${ok ? "ok  " : "FAIL"} ${what}`);
  if (!ok) ++failures;
}

const httpPort = await freePort();
const server = spawn(vwserver, ["--world", world, "--tcp-port", "0", "--udp-port", "0", "--http-port", `${httpPort}`,
  "--web-root", webRoot, "--no-db", "--no-interest", "--stats-interval", "0", "--log-level", "warn"], { stdio: ["ignore", "inherit", "inherit"] });
const stopServer = () => { if (server.exitCode === null) server.kill("SIGTERM"); };
process.on("exit", stopServer);
const deadline = setTimeout(() => { console.error("browser.mjs: over 150 s, giving up"); stopServer(); process.exit(1); }, 150000);

// Wait for the page to be served.
for (let i = 0; ; ++i) {
  try {
    const r = await fetch(`http://127.0.0.1:${httpPort}/`);
    if (r.ok) break;
  } catch {}
  if (i > 100) { console.error("browser.mjs: vwserver never served /"); process.exit(1); }
  await sleep(100);
}

const W = 640, H = 360;
const browser = await puppeteer.launch({
  executablePath: chromium, headless: true,
  args: ["--no-sandbox", "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
         `--window-size=${W},${H}`, "--disable-gpu-sandbox"],
});
try {
  const page = await browser.newPage();
  page.on("pageerror", (e) => { console.log(`page error: ${e.message}`); ++failures; });
  page.on("console", (m) => { if (m.type() === "error" && !m.text().includes("favicon")) console.log(`console: ${m.text()}`); });
  await page.setViewport({ width: W, height: H });
  // Eye at the world's spawn (0, 1.6, 3), looking at the red box at (0, 1, 0).
  const pitch = Math.atan2(-0.6, 3);
  await page.goto(`http://127.0.0.1:${httpPort}/?yaw=0&pitch=${pitch}&fov=70`, { waitUntil: "load" });
  const stats = async () => JSON.parse(await page.$eval("#vw-stats", (e) => e.textContent));
  let s = await stats();
  for (let i = 0; i < 100 && !(s.connected && s.snapshots > 0); ++i) { await sleep(100); s = await stats(); }
  check(s.connected, `the page joined (${JSON.stringify(s)})`);
  await sleep(1000);
  const a = await stats(), ta = Date.now();
  await sleep(3000);
  const b = await stats(), tb = Date.now();
  const rate = (b.snapshots - a.snapshots) / ((tb - ta) / 1000);
  console.log(`snapshots: ${rate.toFixed(1)}/s at 60 Hz ticks; stats ${JSON.stringify(b)}`);
  check(rate > 45 && rate < 70, `snapshots arrive at the tick rate (${rate.toFixed(1)}/s, 60 Hz)`);
  check(b.bodies === 9, `9 bodies drawn (${b.bodies})`);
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

  // Grab and carry: turn right to the yellow ball on its plate (1, 1.151, 3), press on it (the
  // hand reaches, the page sends Grab), walk back half a second holding it, release. The
  // server moved it: its drawn position (from snapshots) is away from where it rested.
  const ballAt = [1, 1.151, 3];
  const gp = Math.atan2(ballAt[1] - 1.6, 1);
  const page2 = await browser.newPage();
  page2.on("pageerror", (e) => { console.log(`page error: ${e.message}`); ++failures; });
  await page2.setViewport({ width: W, height: H });
  await page2.goto(`http://127.0.0.1:${httpPort}/?yaw=${-Math.PI / 2}&pitch=${gp}&fov=70&name=grabber`, { waitUntil: "load" });
  const world = (f, ...a) => page2.evaluate(f, ...a);
  let at = null;
  for (let i = 0; i < 100 && !at; ++i) { await sleep(100); at = await world(() => window.vwWorld.positionOf("grab_ball")); }
  check(at && Math.hypot(at[0] - ballAt[0], at[1] - ballAt[1], at[2] - ballAt[2]) < 0.05, `the ball rests on its plate (${at})`);
  await sleep(500);
  const [gx, gy] = pixelOf({ q: yawPitch(-Math.PI / 2, gp), p: [0, 1.6, 3] }, fr, W, H, ballAt);
  await page2.mouse.move(gx, gy);
  await page2.mouse.down();
  let held = null;
  for (let i = 0; i < 30 && !held; ++i) { await sleep(100); held = await world(() => window.vwWorld.holding()); }
  check(held !== null, `the page grabbed the ball (clicked at ${gx.toFixed(0)}, ${gy.toFixed(0)})`);
  await sleep(300);
  await page2.keyboard.down("KeyS");
  await sleep(600);
  await page2.keyboard.up("KeyS");
  await sleep(500); // standing still: the hand has no speed, the ball drops where it is
  await page2.mouse.up();
  // Until it has settled (two readings 300 ms apart within 2 mm; at most 6 s).
  let after = await world(() => window.vwWorld.positionOf("grab_ball"));
  for (let i = 0; i < 20; ++i) {
    await sleep(300);
    const next = await world(() => window.vwWorld.positionOf("grab_ball"));
    const step = Math.hypot(next[0] - after[0], next[1] - after[1], next[2] - after[2]);
    after = next;
    if (step < 0.002 && i > 2) break;
  }
  const moved = Math.hypot(after[0] - ballAt[0], after[1] - ballAt[1], after[2] - ballAt[2]);
  const corrections = await world(() => window.vwWorld.corrections());
  console.log(`grab: ball from ${ballAt} to ${after.map((x) => x.toFixed(3))}, ${moved.toFixed(2)} m; ${corrections} corrections`);
  check(moved > 0.3, `carrying moved the ball on the server (${moved.toFixed(2)} m)`);
  // The first page (in front again: a background tab draws no frames) sees the ball moved too:
  // the grab went through the server to everyone.
  await page.bringToFront();
  await sleep(1000);
  const seen = await page.evaluate(() => window.vwWorld.positionOf("grab_ball"));
  const seenMoved = Math.hypot(seen[0] - ballAt[0], seen[1] - ballAt[1], seen[2] - ballAt[2]);
  console.log(`the other page draws the ball at ${seen.map((x) => x.toFixed(3))}`);
  check(seenMoved > 0.3, `the other page sees it moved (${seenMoved.toFixed(2)} m from its plate)`);
} finally {
  await browser.close();
  stopServer();
  clearTimeout(deadline);
}
console.log(`web_browser: ${failures ? failures + " failure(s)" : "passed"} in ${((Date.now() - t0) / 1000).toFixed(1)} s`);
process.exit(failures ? 1 : 0);
