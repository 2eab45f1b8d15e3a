// The page follows its region to a standby (docs/OPERATIONS.md, "Finding a region"): a real
// nats-server, two region servers (west, east: a 12 m floor split at x = 0) and a standby on
// loopback, the page served by west's HTTP port and standing in west. West is killed with SIGKILL;
// the page, its WebSocket closed without a Redirect, asks GET /directory of the region servers it
// knows (west, dead, and east, which the directory listed) where west is served now, every 250 ms,
// shows that on its status line, and joins the standby once it has claimed west (3 s after west's
// last heartbeat). Checks that the page streams from the standby within 10 s of the kill and that
// its status line said what it was doing meanwhile. Exit 77 (CTest: skipped) only when chromium or
// nats-server is absent.
import { freePort, launch, openPage, run, sleep, startServer, stats, statusLine, stopAll, until } from "./harness.mjs";
import { regionPageTest, startNats, stopServers, twoRegions } from "./regions_harness.mjs";

// vwserver serves the bundle from beside itself.
const { chromium, vwserver, nats, t, check, deadline, dir } = regionPageTest("web_failover", "failover");
const map = twoRegions(dir, {
  version: 1, name: "two",
  meshes: { slab: { primitive: "box", half_extents: [6, 0.25, 3] }, crate: { primitive: "box", half_extents: [0.25, 0.25, 0.25] } },
  models: [
    { name: "floor", mesh: "slab", kind: "stationary", pose: { p: [0, -0.25, 0] } },
    { name: "crate_w", mesh: "crate", kind: "dynamic", pose: { p: [-3, 0.25, 1.5] } },
    { name: "crate_e", mesh: "crate", kind: "dynamic", pose: { p: [3, 0.25, 1.5] } }],
  spawns: [{ name: "west", pose: { p: [-3, 1.6, 0] } }],
});

const natsPort = await startNats(nats, dir, check);
const bus = ["--regions", map, "--nats", `nats://127.0.0.1:${natsPort}`, "--udp-port", "0", "--no-db"];
const [westHttp, eastHttp, standbyHttp, standbyTcp] = [await freePort(), await freePort(), await freePort(), await freePort()];
const west = await startServer(vwserver, [...bus, "--region", "west", "--tcp-port", "0"], westHttp);
const east = await startServer(vwserver, [...bus, "--region", "east", "--tcp-port", "0"], eastHttp);
// The standby serves HTTP only once it has claimed a region: started here, not waited for.
const standby = run(vwserver, [...bus, "--standby", "--tcp-port", `${standbyTcp}`, "--http-port", `${standbyHttp}`,
  "--stats-interval", "0", "--log-level", "warn"]);
const listed = await until(async () => {
  const d = await (await fetch(`http://127.0.0.1:${eastHttp}/directory`)).json().catch(() => null);
  return d && d.regions?.length === 2 ? d : null;
}, 10000);
check(listed !== null, `both regions in the directory (${JSON.stringify(listed)})`);
check(listed?.self === "east", `east's /directory names its own region as "self" (${listed?.self})`);
const clientsOf = async (port) => {
  const text = await (await fetch(`http://127.0.0.1:${port}/metrics`).catch(() => null))?.text().catch(() => "");
  return Number(/^vw_clients (\d+)/m.exec(text ?? "")?.[1] ?? NaN);
};

const W = 480, H = 270;
const browser = await launch(chromium, W, H);
try {
  // Opened at another name of the host than the directory lists (localhost, not 127.0.0.1): the
  // page learns its region from the server's own "self", not by matching its address.
  const page = await openPage(browser, t, `http://localhost:${westHttp}/`, W, H);
  const joined = await until(async () => { const v = await stats(page); return v.connected && v.snapshots > 10 ? v : null; }, 10000);
  check(joined !== null, `the page joined west (${JSON.stringify(joined ?? (await stats(page)))})`);
  check(await until(async () => (await clientsOf(westHttp)) === 1, 3000), "west has the page as its client");
  await sleep(1000); // the page asks the directory which region its server is (once it streams)

  const killedAt = Date.now();
  west.kill("SIGKILL");
  // Its status line every 100 ms until it streams again (from the standby), at most 20 s.
  const lines = new Set();
  let back = null;
  for (const end = killedAt + 20000; Date.now() < end && !back;) {
    lines.add(await statusLine(page));
    const v = await stats(page);
    if (v.connected && v.snapshots > joined.snapshots + 10 && (await clientsOf(standbyHttp)) === 1) back = v;
    else await sleep(100);
  }
  const seconds = (Date.now() - killedAt) / 1000;
  console.log(`status lines meanwhile: ${[...lines].map((l) => JSON.stringify(l)).join(", ")}`);
  console.log(`streaming from the standby ${seconds.toFixed(1)} s after the kill`);
  check(back !== null, `the page streams from the standby again (${JSON.stringify(back ?? (await stats(page)))})`);
  check(back !== null && seconds < 10, `within 10 s of the kill (${seconds.toFixed(1)} s; the heartbeat lapses after 3 s)`);
  check([...lines].some((l) => l.includes("asking the directory where region west is served now")),
        "its status line said it was looking region west up in the directory");
  const drawn = await until(async () => { const v = await stats(page); return v.bodies === 3 ? v : null; }, 5000);
  check(drawn !== null, `it draws the standby's world: the floor and two crates (${(drawn ?? (await stats(page))).bodies} bodies)`);
  check((await clientsOf(eastHttp)) === 0, "east has no client (the page went back to west's region)");
} finally {
  await browser.close();
  await stopServers([east, standby]); // before nats-server: they release their directory keys
  clearTimeout(deadline);
  stopAll();
}
t.finish("web_failover");
