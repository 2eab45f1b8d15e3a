// Two pages and 20 bots in one world on a CLOSED server (vwserver --auth-key): each page joins
// with a token minted by vwtoken (?token=vwt1...), the bots with their own (vwbots --auth-key).
// Each page's stats count the others' avatars (20 bots + the other page), and a grab from one
// page moves the ball in the other page's view. A page with a token for another server, and
// one with a token that is not one, show a clear error in the status line. The world
// (crowd_world.json) spawns both pages at the ball (B faces away from it: facing it, its
// resting hands stood where A's carry drops the ball, and threw it), and the bots 9 m away,
// beyond their reach for bodies. Exit 77 (CTest: skipped) only when chromium is absent.
import { execFileSync } from "node:child_process";
import { mkdtempSync, readFileSync, rmSync } from "node:fs";
import { tmpdir } from "node:os";
import { join } from "node:path";
import { Checks, chromiumOrSkip, dist, env, freePort, grabAndCarry, launch, openPage, positionOf, run, sleep, startServer, stats, statusLine, stopAll, until } from "./harness.mjs";

const chromium = chromiumOrSkip("web_crowd");
const [vwserver, vwbots, vwtoken, webRoot, world] = env("VWSERVER", "VWBOTS", "VWTOKEN", "VW_WEB_ROOT", "VW_CROWD_WORLD");
const { symmetricFrustum, pixelOf, yawPitch } = await import("./dist/lib.mjs");
const t = new Checks();
const check = t.check.bind(t);
const deadline = setTimeout(() => { console.error("crowd.mjs: over 120 s, giving up"); stopAll(); process.exit(1); }, 120000);

const dir = mkdtempSync(join(tmpdir(), "vw-crowd-"));
process.on("exit", () => rmSync(dir, { recursive: true, force: true }));
const key = join(dir, "world.key");
execFileSync(vwtoken, ["--new-key", key]);
const [httpPort, tcpPort, udpPort] = [await freePort(), await freePort(), await freePort()];
const address = `127.0.0.1:${tcpPort}`;
const mint = (user, server = address) => execFileSync(vwtoken, ["--key", key, "--user", user, "--server", server]).toString().trim();
await startServer(vwserver, ["--world", world, "--tcp-port", `${tcpPort}`, "--udp-port", `${udpPort}`, "--web-root", webRoot,
  "--auth-key", key, "--no-db", "--no-interest"], httpPort);

const W = 480, H = 270;
const url = (q) => `http://127.0.0.1:${httpPort}/?fov=70&${q}`;
const browser = await launch(chromium, W, H);
let bots;
try {
  // A token for another server's address is refused by this one; "vwt1.nonsense" is no token.
  const other = await openPage(browser, t, url(`name=other&token=${mint("other", "127.0.0.1:1")}`), W, H);
  const otherStatus = await until(async () => { const s = await statusLine(other); return /Unauthorised/.test(s) ? s : null; }, 5000);
  check(otherStatus !== null, `a token for another server: the status line says so ("${otherStatus ?? (await statusLine(other))}")`);
  check(!(await stats(other)).connected, "and the page is not connected");
  await other.close();
  const bad = await openPage(browser, t, url("name=bad&token=vwt1.nonsense"), W, H);
  const badStatus = await until(async () => { const s = await statusLine(bad); return /token/.test(s) ? s : null; }, 3000);
  check(badStatus !== null, `a damaged token: the status line names it ("${badStatus ?? (await statusLine(bad))}")`);
  await bad.close();

  // The two pages first (they take the first two spawns): A faces the ball, B the other way.
  const ballAt = [1, 1.151, 3];
  const gp = Math.atan2(ballAt[1] - 1.6, 1);
  const view = `yaw=${-Math.PI / 2}&pitch=${gp}`;
  const a = await openPage(browser, t, url(`${view}&token=${mint("page_a")}`), W, H);
  check(await until(async () => (await stats(a)).connected, 10000), "page A joined with its token");
  const b = await openPage(browser, t, url(`yaw=${Math.PI / 2}&token=${mint("page_b")}`), W, H);
  check(await until(async () => (await stats(b)).connected, 10000), "page B joined with its token");
  const report = join(dir, "bots.json");
  bots = run(vwbots, ["--server", address, "--bots", "20", "--duration", "30", "--rate", "30", "--ramp", "2", "--auth-key", key,
                      "--report", report]);
  const botsExited = new Promise((resolve) => bots.on("exit", resolve));
  // Each sees the 20 bots and the other page (a background tab draws no frames: in front to read).
  for (const [name, page] of [["B", b], ["A", a]]) {
    await page.bringToFront();
    const seen = await until(async () => { const s = await stats(page); return s.avatars === 21 ? s : null; }, 20000);
    check(seen !== null, `page ${name} counts 21 other avatars (${JSON.stringify(seen ?? (await stats(page)))})`);
  }
  // A grabs the ball and carries it; B draws it moved.
  const fr = symmetricFrustum((70 * Math.PI) / 180, W / H, 0.05, 200);
  const pixel = pixelOf({ q: yawPitch(-Math.PI / 2, gp), p: [0, 1.6, 3] }, fr, W, H, ballAt);
  const { after, moved } = await grabAndCarry(a, t, { pixel, ballAt });
  check(moved > 0.3, `page A's carry moved the ball on the server (${moved.toFixed(2)} m)`);
  await b.bringToFront();
  await sleep(1000);
  const seen = await positionOf(b, "grab_ball");
  console.log(`page B draws the ball at ${seen.map((x) => x.toFixed(3))}`);
  // Moved, as A saw it; where exactly is not compared: a ball that still rolls when A's settle
  // wait ends (it once rolled 7 m, see the report) is elsewhere a second later.
  check(dist(seen, ballAt) > 0.3,
        `page B sees it moved (${dist(seen, ballAt).toFixed(2)} m from its plate, ${dist(seen, after).toFixed(3)} m from A's last view)`);
  check(bots.exitCode === null, "the bots are still running");
  // Bandwidth, reported (not asserted): a page (TCP-only over its WebSocket) against the bots'
  // mean (UDP snapshots) on the same world, once the bots' 30 s run wrote its report.
  await b.bringToFront();
  await sleep(1500);
  const pageKbps = (await stats(b)).kbps;
  await Promise.race([botsExited, sleep(30000)]);
  try {
    const r = JSON.parse(readFileSync(report, "utf8"));
    console.log(`bandwidth down: page B ${pageKbps} kbit/s (WebSocket, TCP-only) vs bots mean ${r.kbps_down.mean.toFixed(1)} ` +
                `kbit/s, max ${r.kbps_down.max.toFixed(1)} (UDP); bots joined ${r.joined}, ${r.commands_rejected} commands refused ` +
                `${JSON.stringify(r.refusals)}`);
    check(r.joined === 20 && r.failed === 0, `the 20 bots joined with their own tokens (${r.joined} joined, ${r.failed} failed)`);
  } catch (e) {
    check(false, `vwbots wrote its report (${e.message})`);
  }
} finally {
  await browser.close();
  stopAll();
  clearTimeout(deadline);
}
t.finish("web_crowd");
