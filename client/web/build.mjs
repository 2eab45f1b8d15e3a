// Builds the web client: FlatBuffers TypeScript from schema/vw.fbs (flatc --ts), then the page's
// bundle (esbuild) and the tests' library. `node build.mjs OUT_DIR` (default: dist).
import { execFileSync } from "node:child_process";
import { copyFileSync, mkdirSync, rmSync } from "node:fs";
import { dirname, join, resolve } from "node:path";
import { fileURLToPath } from "node:url";
import * as esbuild from "esbuild";

const here = dirname(fileURLToPath(import.meta.url));
const out = resolve(process.argv[2] ?? join(here, "dist"));
const flatc = process.env.FLATC ?? "flatc";
const gen = join(here, "gen");
rmSync(gen, { recursive: true, force: true });
try {
  execFileSync(flatc, ["--ts", "-o", gen, join(here, "../../schema/vw.fbs")], { stdio: "inherit" });
} catch (e) {
  console.error(`build.mjs: '${flatc} --ts' failed (${e.message}): install flatbuffers-compiler or set FLATC`);
  process.exit(1);
}
mkdirSync(out, { recursive: true });
await esbuild.build({
  entryPoints: [join(here, "src/main.ts")], bundle: true, format: "esm", target: "es2020",
  outfile: join(out, "vw.js"), minify: true, sourcemap: false, logLevel: "warning",
});
copyFileSync(join(here, "index.html"), join(out, "index.html"));
await esbuild.build({
  entryPoints: [join(here, "src/lib.ts")], bundle: true, format: "esm", platform: "node",
  outfile: join(here, "test/dist/lib.mjs"), logLevel: "warning",
});
// The browser test's emulated headset (test/xr_emulator.mjs), injected by test/webxr.mjs.
await esbuild.build({
  entryPoints: [join(here, "test/xr_emulator.mjs")], bundle: true, format: "iife", target: "es2020",
  outfile: join(here, "test/dist/xr_emulator.js"), logLevel: "warning",
});
console.log(`build.mjs: ${join(out, "vw.js")} and ${join(out, "index.html")}`);
