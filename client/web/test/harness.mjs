// What the browser tests share: a free loopback port, vwserver and vwbots as child processes
// (stopped by their PIDs when the test ends), Debian's chromium headless with software WebGL,
// the page's stats, and the grab-and-carry of the yellow ball in the test worlds.
import { spawn } from "node:child_process";
import { existsSync } from "node:fs";
import { createServer } from "node:net";

export const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

// Exit 77 (CTest: skipped) when chromium is absent; the path otherwise.
export function chromiumOrSkip(test) {
  const chromium = process.env.CHROMIUM ?? ["/usr/bin/chromium", "/usr/bin/chromium-browser"].find(existsSync);
  if (!chromium) {
    console.error(`\n*** ${test} SKIPPED: no chromium (apt-get install chromium, or set CHROMIUM=path);`);
    console.error("*** scripts/setup.sh test installs it so that CI runs this test. ***\n");
    process.exit(77);
  }
  return chromium;
}

export function env(...names) {
  const out = names.map((n) => process.env[n]);
  const missing = names.filter((n, i) => !out[i]);
  if (missing.length) {
    console.error(`${process.argv[1]}: set ${missing.join(", ")} (ctest does)`);
    process.exit(2);
  }
  return out;
}

export const freePort = () => new Promise((resolve) => {
  const s = createServer().listen(0, "127.0.0.1", () => {
    const { port } = s.address();
    s.close(() => resolve(port));
  });
});

export class Checks {
  failures = 0;
  t0 = Date.now();
  check(ok, what) {
    console.log(`${ok ? "ok  " : "FAIL"} ${what}`);
    if (!ok) ++this.failures;
  }
  finish(name) {
    console.log(`${name}: ${this.failures ? this.failures + " failure(s)" : "passed"} in ${((Date.now() - this.t0) / 1000).toFixed(1)} s`);
    process.exit(this.failures ? 1 : 0);
  }
}

// Child processes, each stopped by its own PID at exit.
const children = [];
export function run(file, args, opts = {}) {
  const p = spawn(file, args, { stdio: ["ignore", "inherit", "inherit"], ...opts });
  children.push(p);
  return p;
}
export function stopAll() {
  for (const p of children) if (p.exitCode === null && p.signalCode === null) p.kill("SIGTERM");
}
process.on("exit", stopAll);

// vwserver on loopback serving the page on httpPort; resolves once / answers.
export async function startServer(vwserver, args, httpPort) {
  const server = run(vwserver, [...args, "--http-port", `${httpPort}`, "--stats-interval", "0", "--log-level", "warn"]);
  for (let i = 0; ; ++i) {
    try {
      const r = await fetch(`http://127.0.0.1:${httpPort}/`);
      if (r.ok) return server;
    } catch {}
    if (i > 100 || server.exitCode !== null) {
      console.error(`${process.argv[1]}: vwserver never served / (exit ${server.exitCode})`);
      process.exit(1);
    }
    await sleep(100);
  }
}

export async function launch(chromium, W, H) {
  const puppeteer = (await import("puppeteer-core")).default;
  return puppeteer.launch({
    executablePath: chromium, headless: true,
    args: ["--no-sandbox", "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
           `--window-size=${W},${H}`, "--disable-gpu-sandbox"],
  });
}

// `init`: a script run in the page before its own (the XR test's emulated headset).
export async function openPage(browser, checks, url, W, H, init = null) {
  const page = await browser.newPage();
  if (init) await page.evaluateOnNewDocument(init);
  page.on("pageerror", (e) => checks.check(false, `no page error (${e.message})`));
  page.on("console", (m) => { if (m.type() === "error" && !m.text().includes("favicon")) console.log(`console: ${m.text()}`); });
  await page.setViewport({ width: W, height: H });
  await page.goto(url, { waitUntil: "load" });
  return page;
}

export const stats = async (page) => JSON.parse(await page.$eval("#vw-stats", (e) => e.textContent));
export const statusLine = (page) => page.$eval("#vw-status", (e) => e.textContent);

// Polls f every 100 ms until it returns something truthy or `ms` pass; the last value.
export async function until(f, ms) {
  let v = await f();
  for (const end = Date.now() + ms; !v && Date.now() < end;) {
    await sleep(100);
    v = await f();
  }
  return v;
}

const dist = (a, b) => Math.hypot(a[0] - b[0], a[1] - b[1], a[2] - b[2]);
export const positionOf = (page, name) => page.evaluate((n) => window.vwWorld.positionOf(n), name);

// Grab and carry: the page (its head at the spawn, turned to the yellow ball on its plate)
// presses on the ball (the hand reaches, the page sends Grab), walks back `walkMs` (and on until
// the ball is 0.6 m off its plate) holding it,
// stands still half a second and releases, then waits for the ball to settle (two readings
// 300 ms apart within 2 mm; at most 6 s). Returns where the page draws it, and the metres moved.
export async function grabAndCarry(page, checks, { pixel, ballAt, walkMs = 600 }) {
  const world = (f, ...a) => page.evaluate(f, ...a);
  const at = await until(() => positionOf(page, "grab_ball"), 10000);
  checks.check(at && dist(at, ballAt) < 0.05, `the ball rests on its plate (${at})`);
  // Joined and drawing (the view stands at the spawn from the first frame after Welcome).
  await until(async () => (await stats(page)).snapshots > 30, 10000);
  await sleep(500);
  await page.mouse.move(pixel[0], pixel[1]);
  await page.mouse.down();
  const held = await until(() => world(() => window.vwWorld.holding()), 10000);
  checks.check(held !== null, `the page grabbed the ball (clicked at ${pixel[0].toFixed(0)}, ${pixel[1].toFixed(0)}; ` +
                              `status "${await statusLine(page)}"; ${(await stats(page)).refused} commands refused: ` +
                              `${await world(() => window.vwWorld.refusals())})`);
  await sleep(300);
  // Walk back at least walkMs and until the page draws the held ball 0.6 m off its plate (at
  // most 6 s): on a loaded machine the page's frames, and so its walking, slow down.
  await page.keyboard.down("KeyS");
  await sleep(walkMs);
  await until(async () => {
    const p = await positionOf(page, "grab_ball");
    return p && dist(p, ballAt) >= 0.6;
  }, 6000);
  await page.keyboard.up("KeyS");
  await sleep(500); // standing still: the hand has no speed, the ball drops where it is
  const released = await positionOf(page, "grab_ball");
  await page.mouse.up();
  const after = await settled(page, "grab_ball");
  const moved = dist(after, ballAt);
  console.log(`grab: ball from ${ballAt} to ${after.map((x) => x.toFixed(3))}, ${moved.toFixed(2)} m; ` +
              `${await world(() => window.vwWorld.corrections())} corrections; ${(await stats(page)).refused} commands refused; ` +
              `released at ${JSON.stringify(released)}`);
  return { after, moved, released };
}

// Where the page draws `name` once it has come to rest: two readings 300 ms apart within 2 mm
// (at most 6 s).
export async function settled(page, name) {
  let at = await positionOf(page, name);
  for (let i = 0; i < 20; ++i) {
    await sleep(300);
    const next = await positionOf(page, name);
    const step = dist(next, at);
    at = next;
    if (step < 0.002 && i > 2) break;
  }
  return at;
}
export { dist };
