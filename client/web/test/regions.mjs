// The page walks across a region border (docs/OPERATIONS.md, "Regions"): a real nats-server and
// two region servers (west, east: a 14 m floor split at x = 0) on loopback, the page served by
// west's HTTP port. It walks east; west sends a Redirect naming east's web address and an arrival
// ticket, the page opens east's /ws beside west's, switches once east's stream covers its render
// time, and streams from east. Each frame the page's own head as its snapshots carry it (the
// buffer at the render time) is recorded: across the crossing, no step over 0.15 m beyond the
// walk's own motion since the previous new pose, and no time standing still while walking, less
// its longest frame (a gap in received poses), over a loaded machine's tolerance.
// `node regions.mjs closed`: the same with closed servers (--auth-key, one key file for both):
// the page joins west with a connect token from vwtoken, and west's Redirect carries one east
// minted. Exit 77 (CTest: skipped) only when chromium or nats-server is absent.
import { execFileSync } from "node:child_process";
import { join } from "node:path";
import { env, freePort, launch, openPage, sleep, startServer, stats, statusLine, stopAll, until } from "./harness.mjs";
import { regionPageTest, startNats, stopServers, twoRegions } from "./regions_harness.mjs";

const closed = process.argv[2] === "closed";
const { chromium, vwserver, webRoot, nats, t, check, deadline, dir } =
  regionPageTest(closed ? "web_regions_closed" : "web_regions", "regions");
const [vwtoken] = closed ? env("VWTOKEN") : [];
const map = twoRegions(dir, {
  version: 1, name: "walk",
  meshes: { slab: { primitive: "box", half_extents: [7, 0.25, 2] }, wall: { primitive: "box", half_extents: [0.1, 1.5, 2] },
            crate: { primitive: "box", half_extents: [0.25, 0.25, 0.25] } },
  models: [
    { name: "floor", mesh: "slab", kind: "stationary", pose: { p: [0, -0.25, 0] } },
    { name: "wall_w", mesh: "wall", kind: "stationary", pose: { p: [-6.5, 1.5, 0] } },
    { name: "wall_e", mesh: "wall", kind: "stationary", pose: { p: [6.5, 1.5, 0] } },
    { name: "crate_w", mesh: "crate", kind: "dynamic", pose: { p: [-3, 0.25, 1.5] } },
    { name: "crate_e", mesh: "crate", kind: "dynamic", pose: { p: [3, 0.25, 1.5] } }],
  spawns: [{ name: "west", pose: { p: [-1, 1.6, 0] } }],
});

const natsPort = await startNats(nats, dir, check);
const key = join(dir, "world.key");
if (closed) execFileSync(vwtoken, ["--new-key", key]);
const servers = [];
const westTcp = await freePort();
const region = async (name, tcp = 0) => {
  const http = await freePort();
  servers.push(await startServer(vwserver, ["--regions", map, "--region", name, "--nats", `nats://127.0.0.1:${natsPort}`,
    "--tcp-port", `${tcp}`, "--udp-port", "0", "--no-db", ...(closed ? ["--auth-key", key] : [])], http));
  return http;
};
const westHttp = await region("west", westTcp), eastHttp = await region("east");
const clientsOf = async (port) => {
  const text = await (await fetch(`http://127.0.0.1:${port}/metrics`)).text();
  return Number(/^vw_clients (\d+)/m.exec(text)?.[1] ?? NaN);
};
// Both in the directory before the walk (a crossing asks the neighbour over the bus).
const listed = await until(async () => {
  const d = await (await fetch(`http://127.0.0.1:${westHttp}/directory`)).json().catch(() => null);
  return d && d.regions?.length === 2 ? d : null;
}, 10000);
check(listed !== null, `both regions in the directory (${JSON.stringify(listed)})`);
const webOf = (name) => listed?.regions.find((r) => r.name === name)?.web_address;
check(webOf("west") === `127.0.0.1:${westHttp}` && webOf("east") === `127.0.0.1:${eastHttp}`,
      `the directory gives each region's web address (west ${webOf("west")}, east ${webOf("east")})`);

const W = 480, H = 270;
const browser = await launch(chromium, W, H);
try {
  // Facing +x (yaw -pi/2: forward is (-sin yaw, 0, -cos yaw)), at the spawn 1 m west of the border.
  const token = closed
    ? "&token=" + execFileSync(vwtoken, ["--key", key, "--user", "walker", "--server", `127.0.0.1:${westTcp}`]).toString().trim()
    : "";
  const page = await openPage(browser, t, `http://127.0.0.1:${westHttp}/?yaw=${-Math.PI / 2}&pitch=0${token}`, W, H);
  const joined = await until(async () => { const v = await stats(page); return v.connected && v.snapshots > 10 ? v : null; }, 10000);
  check(joined !== null, `the page joined west (${JSON.stringify(joined ?? (await stats(page)))})`);
  // Each frame: the page's own head as received (null until its snapshots carry it), wall time.
  await page.evaluate(() => {
    window.vwTrack = [];
    const step = () => {
      const own = window.vwWorld.own(0);
      window.vwTrack.push({ t: performance.now(), p: own ? own.p.slice() : null, r: window.vwWorld.redirects() });
      if (window.vwTrack.length < 20000) requestAnimationFrame(step);
    };
    requestAnimationFrame(step);
  });
  await sleep(300);
  await page.keyboard.down("KeyW");
  const redirected = await until(() => page.evaluate(() => window.vwWorld.redirects() > 0 || null), 15000);
  // On in east for a second: its avatar moves, so east sends a snapshot every tick.
  const a = await stats(page);
  await sleep(1000);
  const b = await stats(page);
  await page.keyboard.up("KeyW");
  await sleep(300);
  check(redirected, `the page followed the Redirect (status "${await statusLine(page)}"; ` +
                    `${await page.evaluate(() => window.vwWorld.redirectFailure())})`);
  check(b.bodies === 5, `it draws east's world: the floor, two walls, two crates (${b.bodies} bodies)`);
  check(b.connected && b.snapshots > a.snapshots + 20,
        `it streams after the crossing (${b.snapshots - a.snapshots} snapshots in the second after it)`);
  const [westClients, eastClients] = await until(async () => {
    const c = [await clientsOf(westHttp), await clientsOf(eastHttp)];
    return c[0] === 0 && c[1] === 1 ? c : null;
  }, 5000) ?? [await clientsOf(westHttp), await clientsOf(eastHttp)];
  check(westClients === 0 && eastClients === 1, `from east now: west has ${westClients} clients, east ${eastClients}`);

  const track = await page.evaluate(() => window.vwTrack);
  // Every frame since its head first came in its snapshots.
  const seen = track.filter((f) => f.p);
  const switchAt = track.find((f) => f.r > 0)?.t ?? Infinity;
  // A step beyond the walk's own motion since the last new pose (1.5 m/s times that time: after
  // a long frame or a late snapshot the pose catches up) is a jump; a stretch of frames without a new pose, less its longest
  // frame (nothing new can be drawn inside one frame), is a gap in the received poses.
  let maxStep = 0, stepAt = 0, maxJump = 0, longest = 0, stillAt = 0, maxFrame = 0, maxGap = 0, gapAt = 0;
  let stillSince = seen[0]?.t ?? 0, stillFrame = 0;
  for (let i = 1; i < seen.length; ++i) {
    const [p, q] = [seen[i - 1], seen[i]];
    const d = Math.hypot(q.p[0] - p.p[0], q.p[1] - p.p[1], q.p[2] - p.p[2]);
    const dt = q.t - p.t;
    if (d > maxStep) [maxStep, stepAt] = [d, q.p[0]];
    // Held to account across the crossing: from the head's first frame past the border (its
    // server asks the neighbour, the Redirect comes, the page opens east) to 0.5 s after the
    // switch. Elsewhere one server streams as ever and a loaded machine's stalls (a tick 0.5 s
    // late in one run) are not the crossing's: printed, not held.
    const crossing = p.p[0] >= 0 && q.t <= switchAt + 500;
    maxFrame = Math.max(maxFrame, dt);
    stillFrame = Math.max(stillFrame, dt);
    // Standing still while walking (from the first step on): no new pose.
    if (d > 1e-6) {
      if (q.p[0] > -0.9 && q.t - stillSince > longest) [longest, stillAt] = [q.t - stillSince, q.p[0]];
      if (crossing) maxJump = Math.max(maxJump, d - 1.5 * (q.t - stillSince) / 1000);
      if (crossing && q.t - stillSince - stillFrame > maxGap) [maxGap, gapAt] = [q.t - stillSince - stillFrame, q.p[0]];
      stillSince = q.t;
      stillFrame = 0;
    }
  }
  // Across the switch (the last frame from west to the first from east): its step and time.
  const k = seen.findIndex((f) => f.r > 0);
  const across = k > 0 ? { step: Math.hypot(...[0, 1, 2].map((i) => seen[k].p[i] - seen[k - 1].p[i])), ms: seen[k].t - seen[k - 1].t } : null;
  console.log(`the switch: ${across ? `a step of ${across.step.toFixed(3)} m over ${across.ms.toFixed(0)} ms at x ${seen[k].p[0].toFixed(2)}` : "not seen"}`);
  const xs = seen.map((f) => f.p[0]);
  console.log(`the walk: ${seen.length} frames, x ${Math.min(...xs).toFixed(2)} -> ${Math.max(...xs).toFixed(2)}; ` +
              `largest step ${maxStep.toFixed(3)} m (at x ${stepAt.toFixed(2)}), longest without a new pose ${longest.toFixed(0)} ms ` +
              `(ending at x ${stillAt.toFixed(2)}), longest frame ${maxFrame.toFixed(0)} ms; across the crossing: ` +
              `${maxJump.toFixed(3)} m beyond the walk, ${maxGap.toFixed(0)} ms without a new pose beyond a frame (at x ${gapAt.toFixed(2)})`);
  check(Math.max(...xs) > 0.25, `the head went past the border (x ${Math.max(...xs).toFixed(2)})`);
  check(maxJump < 0.15, `no jump of its own avatar across the crossing (${maxJump.toFixed(3)} m beyond the walk; < 0.15 m)`);
  // 100 ms is the aim; on a loaded 2-core machine the servers' ticks stretch too, so the test
  // holds the gap to 150 ms.
  check(maxGap < 150, `no gap in its received poses across the crossing (${maxGap.toFixed(0)} ms beyond a frame; aim 100, tolerance 150)`);
} finally {
  await browser.close();
  await stopServers(servers); // before nats-server: they release their directory keys
  clearTimeout(deadline);
  stopAll();
}
t.finish(closed ? "web_regions_closed" : "web_regions");
