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
  check(b.bodies === 7, `7 bodies drawn (${b.bodies})`);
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
} finally {
  await browser.close();
  stopServer();
  clearTimeout(deadline);
}
console.log(`web_browser: ${failures ? failures + " failure(s)" : "passed"} in ${((Date.now() - t0) / 1000).toFixed(1)} s`);
process.exit(failures ? 1 : 0);
