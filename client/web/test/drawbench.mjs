// The page's cost with 1,000 bodies in view, in Debian's chromium headless with software WebGL
// (SwiftShader): frames per second, a frame's update (poses into the scene) and render-call
// time, and a snapshot's decode time, as the page's own stats report them. Reported, never
// asserted (docs/PERFORMANCE.md, "Web client"):
//   cmake --build --preset ci --target vw_web_drawbench
// A generated world: a floor and 1,000 boxes (10 cm) in a 40 x 25 grid in front of the spawn,
// dropped from 0.5 - 1.5 m so that they move for the first seconds and then settle; the server
// runs --no-interest, so every body is streamed to the page.
import { mkdtempSync, writeFileSync, rmSync } from "node:fs";
import { tmpdir } from "node:os";
import { join } from "node:path";
import { chromiumOrSkip, env, freePort, launch, openPage, sleep, startServer, stats, stopAll, until, Checks } from "./harness.mjs";

const chromium = chromiumOrSkip("drawbench");
const [vwserver, webRoot] = env("VWSERVER", "VW_WEB_ROOT");
const dir = mkdtempSync(join(tmpdir(), "vw-drawbench-"));
const models = [{ name: "floor", mesh: "floor", kind: "stationary", pose: { p: [0, -0.25, 0] }, material: { color: "#6ea05a" } }];
for (let i = 0; i < 1000; ++i) {
  const x = -6 + (i % 40) * 0.3, z = -8 + Math.floor(i / 40) * 0.3, y = 0.5 + (i % 7) / 6;
  models.push({ name: `box_${i}`, mesh: "box", kind: "dynamic", pose: { p: [x, y, z] }, material: { color: "#c03030", density: 500 } });
}
const world = { version: 1, name: "draw bench", meshes: { floor: { primitive: "box", half_extents: [20, 0.25, 20] },
  box: { primitive: "box", half_extents: [0.05, 0.05, 0.05] } }, models,
  spawns: [{ name: "front", pose: { p: [0, 1.6, 4] } }] };
const worldFile = join(dir, "world.json");
writeFileSync(worldFile, JSON.stringify(world));

const httpPort = await freePort();
await startServer(vwserver, ["--world", worldFile, "--tcp-port", "0", "--udp-port", "0", "--web-root", webRoot, "--no-db",
  "--no-interest", "--max-clients", "4"], httpPort);
const t = new Checks();
const deadline = setTimeout(() => { console.error("drawbench.mjs: over 120 s, giving up"); stopAll(); process.exit(1); }, 120000);
try {
  for (const [W, H] of [[640, 360], [1280, 720]]) {
    const browser = await launch(chromium, W, H);
    const page = await openPage(browser, t, `http://127.0.0.1:${httpPort}/?yaw=0&pitch=-0.3&fov=70`, W, H);
    await until(async () => (await stats(page)).bodies >= 1000, 30000);
    const rows = [];
    for (let i = 0; i < 6; ++i) {
      await sleep(1100);
      rows.push(await stats(page));
    }
    const mean = (k) => rows.reduce((a, r) => a + (r[k] ?? 0), 0) / rows.length;
    console.log(`${W}x${H}, ${rows.at(-1).bodies} bodies drawn: ${mean("fps").toFixed(1)} fps, update ${mean("update_ms").toFixed(2)} ms, ` +
                `render call ${mean("render_ms").toFixed(2)} ms per frame; decode ${mean("decode_ms").toFixed(3)} ms per snapshot; ` +
                `${mean("kbps").toFixed(0)} kbit/s (means of 6 one-second windows)`);
    t.check(rows.at(-1).bodies >= 1000, `1,000 bodies drawn (${rows.at(-1).bodies})`);
    await browser.close();
  }
} finally {
  clearTimeout(deadline);
  stopAll();
  rmSync(dir, { recursive: true, force: true });
}
t.finish("drawbench");
