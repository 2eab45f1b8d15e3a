// The page throws a ball across a region border as docs/OPERATIONS.md tells a person to ("Walk
// across in the browser": click one to hold it, walk towards the border and let go while
// walking, before you cross): a real nats-server and two region servers (west, east: a floor split
// at x = 0) on loopback, the page served by west, a ball on a plate 1 m ahead of its spawn. The page
// clicks the ball, walks towards the border holding it, lets go 0.6 m before the border while
// walking and stops. Checks that the ball was handed from west to east (their handoff counters)
// and that the page draws it in east, on the floor (when it has settled, or after 6 s). Exit 77 (CTest: skipped) only when chromium or
// nats-server is absent.
import { freePort, launch, openPage, positionOf, settled, sleep, startServer, stats, statusLine, stopAll, until } from "./harness.mjs";
import { regionPageTest, startNats, stopServers, twoRegions } from "./regions_harness.mjs";

// vwserver serves the bundle from beside itself.
const { chromium, vwserver, nats, t, check, deadline, dir } = regionPageTest("web_regions_throw", "throw");
// The ball on a plate 1 m ahead of the spawn (towards +x), below the eye (as in browser.mjs).
const spawn = [-2, 1.6, 0], ball = [-1, 1.151, 0];
const map = twoRegions(dir, {
  version: 1, name: "throw",
  meshes: { slab: { primitive: "box", half_extents: [6, 0.25, 3] }, plate: { primitive: "box", half_extents: [0.2, 0.05, 0.2] },
            wall_x: { primitive: "box", half_extents: [0.1, 0.5, 3] }, wall_z: { primitive: "box", half_extents: [6, 0.5, 0.1] },
            ball: { primitive: "ico_sphere", radius: 0.15 }, crate: { primitive: "box", half_extents: [0.25, 0.25, 0.25] } },
  models: [
    { name: "floor", mesh: "slab", kind: "stationary", pose: { p: [0, -0.25, 0] } },
    { name: "plate", mesh: "plate", kind: "stationary", pose: { p: [ball[0], 0.95, ball[2]] } },
    // A pen the ball rolls about in, 2.5 m into east (a rolling ball hardly slows).
    { name: "wall_e", mesh: "wall_x", kind: "stationary", pose: { p: [2.5, 0.5, 0] } },
    { name: "wall_s", mesh: "wall_z", kind: "stationary", pose: { p: [0, 0.5, 2.9] } },
    { name: "wall_n", mesh: "wall_z", kind: "stationary", pose: { p: [0, 0.5, -2.9] } },
    { name: "grab_ball", mesh: "ball", kind: "dynamic", pose: { p: ball }, material: { friction: 0.9, restitution: 0.1 } },
    { name: "crate_e", mesh: "crate", kind: "dynamic", pose: { p: [4, 0.25, -2] } }],
  spawns: [{ name: "west", pose: { p: spawn } }],
});
const natsPort = await startNats(nats, dir, check);
const bus = ["--regions", map, "--nats", `nats://127.0.0.1:${natsPort}`, "--tcp-port", "0", "--udp-port", "0", "--no-db"];
const [westHttp, eastHttp] = [await freePort(), await freePort()];
const servers = [await startServer(vwserver, [...bus, "--region", "west"], westHttp),
                 await startServer(vwserver, [...bus, "--region", "east"], eastHttp)];
const metric = async (port, name) => {
  const text = await (await fetch(`http://127.0.0.1:${port}/metrics`)).text();
  return Number(new RegExp(`^${name}\\{region="[a-z]+"\\} ([0-9.e+-]+)`, "m").exec(text)?.[1] ?? NaN);
};
const listed = await until(async () => {
  const d = await (await fetch(`http://127.0.0.1:${westHttp}/directory`)).json().catch(() => null);
  return d && d.regions?.length === 2 ? d : null;
}, 10000);
check(listed !== null, "both regions in the directory");

const W = 480, H = 270;
const browser = await launch(chromium, W, H);
try {
  // Facing +x (forward is (-sin yaw, 0, -cos yaw)), looking down at the ball.
  const pitch = Math.atan2(ball[1] - spawn[1], ball[0] - spawn[0]);
  const page = await openPage(browser, t, `http://127.0.0.1:${westHttp}/?yaw=${-Math.PI / 2}&pitch=${pitch}&fov=70`, W, H);
  const joined = await until(async () => { const v = await stats(page); return v.connected && v.snapshots > 3 ? v : null; }, 10000);
  check(joined !== null, "the page joined west");
  const at = await until(() => positionOf(page, "grab_ball"), 10000);
  check(at && Math.hypot(at[0] - ball[0], at[1] - ball[1], at[2] - ball[2]) < 0.05, `the ball rests on its plate (${at})`);
  await sleep(500);
  // Click it (it is straight ahead: the middle of the view) and hold it.
  await page.mouse.move(W / 2, H / 2);
  await page.mouse.down();
  const held = await until(() => page.evaluate(() => window.vwWorld.holding()), 10000);
  check(held !== null, `the page holds the ball (status "${await statusLine(page)}"; refused: ${await page.evaluate(() => window.vwWorld.refusals())})`);
  await sleep(300);
  // Walk towards the border; let go while walking once the page draws the ball 0.6 m before it.
  await page.keyboard.down("KeyW");
  const near = await until(async () => { const p = await positionOf(page, "grab_ball"); return p && p[0] > -0.6 ? p : null; }, 6000);
  await page.mouse.up();
  await sleep(100);
  await page.keyboard.up("KeyW");
  check(near !== null, `it carried the ball towards the border (let go at ${near?.map((x) => x.toFixed(2))})`);
  const handed = await until(async () => (await metric(eastHttp, "vw_region_handoffs_in_total")) >= 1 ? true : null, 8000);
  const after = await settled(page, "grab_ball");
  const [westOut, eastIn] = [await metric(westHttp, "vw_region_handoffs_out_total"), await metric(eastHttp, "vw_region_handoffs_in_total")];
  console.log(`the ball: let go at x ${near?.[0].toFixed(2)}, at rest at (${after?.map((x) => x.toFixed(2))}); ` +
              `west handed out ${westOut}, east took in ${eastIn}; page ${JSON.stringify(await stats(page))}`);
  check(handed && westOut >= 1 && eastIn >= 1, `west handed the ball to east (west out ${westOut}, east in ${eastIn})`);
  check(after && after[0] > 0 && after[0] < 2.5, `the page draws it in east, in its pen (x ${after?.[0].toFixed(2)})`);
  check(after && after[1] > 0 && after[1] < 0.3, `on the floor (y ${after?.[1].toFixed(2)})`);
} finally {
  await browser.close();
  await stopServers(servers); // before nats-server: they release their directory keys
  clearTimeout(deadline);
  stopAll();
}
t.finish("web_regions_throw");
