// What the region tests of the page share (regions.mjs, failover.mjs, throw.mjs): their start,
// nats-server with JetStream on a free loopback port (a child process of harness.mjs's, stopped
// with the rest), and a world file split into two regions at x = 0 (west, east).
import { existsSync, mkdtempSync, rmSync, writeFileSync } from "node:fs";
import { createConnection } from "node:net";
import { tmpdir } from "node:os";
import { join } from "node:path";
import { Checks, chromiumOrSkip, env, freePort, run, stopAll, until } from "./harness.mjs";

// Exit 77 (CTest: skipped) when nats-server is absent; its path otherwise.
export function natsOrSkip(test) {
  const nats = process.env.NATS_SERVER ?? ["/usr/bin/nats-server", "/usr/sbin/nats-server"].find(existsSync);
  if (!nats) {
    console.error(`\n*** ${test} SKIPPED: no nats-server (scripts/install-deps.sh installs it) ***\n`);
    process.exit(77);
  }
  return nats;
}

// What each region page test starts with: chromium and nats-server (or exit 77, skipped, naming
// `test`), vwserver and the bundle's directory from VWSERVER and VW_WEB_ROOT, its checks, a 60 s
// limit (`deadline`, cleared when it ends) and a run directory `vw-web-NAME-*` removed at exit.
export function regionPageTest(test, name) {
  const chromium = chromiumOrSkip(test);
  const [vwserver, webRoot] = env("VWSERVER", "VW_WEB_ROOT");
  const nats = natsOrSkip(test);
  const t = new Checks();
  const deadline = setTimeout(() => { console.error(`${name}.mjs: over 60 s, giving up`); stopAll(); process.exit(1); }, 60000);
  const dir = mkdtempSync(join(tmpdir(), `vw-web-${name}-`));
  process.on("exit", () => rmSync(dir, { recursive: true, force: true }));
  return { chromium, vwserver, webRoot, nats, t, check: t.check.bind(t), deadline, dir };
}

// Started with its store in `dir`; its port once it takes a connection (checked).
export async function startNats(nats, dir, check) {
  const port = await freePort();
  run(nats, ["-js", "-a", "127.0.0.1", "-p", `${port}`, "-sd", join(dir, "js")], { stdio: "ignore" });
  const up = await until(() => new Promise((resolve) => {
    const c = createConnection(port, "127.0.0.1", () => { c.destroy(); resolve(true); });
    c.on("error", () => resolve(false));
  }), 10000);
  check(up, `nats-server listens on 127.0.0.1:${port}`);
  return port;
}

// Writes `world` (docs/WORLD_FORMAT.md) and a map of it with west (x < 0) and east (x >= 0),
// margin 1 m, into `dir`; the map's path.
export function twoRegions(dir, world) {
  writeFileSync(join(dir, `${world.name}.json`), JSON.stringify(world));
  const map = join(dir, `${world.name}-regions.json`);
  writeFileSync(map, JSON.stringify({
    world: `${world.name}.json`, margin: 1.0,
    regions: [{ name: "west", min: [-20, -20], max: [0, 20] }, { name: "east", min: [0, -20], max: [20, 20] }],
  }));
  return map;
}

// SIGTERM to each region server still running, resolved once all have exited: before nats-server
// stops (stopAll), so that they release their directory keys.
export function stopServers(servers) {
  return Promise.all(servers.map((p) => new Promise((resolve) => {
    if (p.exitCode !== null || p.signalCode !== null) return resolve();
    p.on("exit", resolve);
    p.kill("SIGTERM");
  })));
}
