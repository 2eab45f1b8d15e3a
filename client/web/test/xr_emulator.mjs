// An emulated headset for the browser test (web_xr): Meta's Immersive Web Emulation Runtime
// (npm `iwer`) installed as the page's navigator.xr before the page's own script runs (headless
// chromium offers no immersive-vr session of its own). build.mjs bundles this file into
// test/dist/xr_emulator.js; webxr.mjs injects it with evaluateOnNewDocument. Test code only: the
// page itself never loads it.
import { XRDevice, metaQuest3 } from "iwer";

const device = new XRDevice(metaQuest3);
device.stereoEnabled = true; // two eyes side by side in the canvas (the emulator's default is one)
device.installRuntime({ forceInstall: true });

// Moves the headset ("head") or a controller ("left", "right") to `to` (metres, the device's
// floor space) in `ms` at an even speed: a teleport would be a head or hand faster than the
// server allows, and corrected. The position is set from the frame clock in the window's
// animation frames, which also run the emulator's XR frames, so every XR frame sees the pose of
// its own time (a timer starved by a slow frame moved the controller in jumps). With
// `releaseAfterMs`, the controller's trigger goes up that far into the move.
function move(part, to, ms, releaseAfterMs = null) {
  const target = part === "head" ? device : device.controllers[part];
  const from = [target.position.x, target.position.y, target.position.z];
  return new Promise((done) => {
    let t0 = null;
    const frame = (now) => {
      t0 ??= now;
      const k = Math.min(1, (now - t0) / ms);
      target.position.set(...from.map((x, i) => x + (to[i] - x) * k));
      if (releaseAfterMs !== null && now - t0 >= releaseAfterMs) {
        device.controllers[part].updateButtonValue("trigger", 0);
        releaseAfterMs = null;
      }
      if (k < 1) requestAnimationFrame(frame);
      else done();
    };
    requestAnimationFrame(frame);
  });
}

window.vwXrDevice = {
  position: (part) => {
    const t = part === "head" ? device : device.controllers[part];
    return [t.position.x, t.position.y, t.position.z];
  },
  move,
  trigger: (side, value) => device.controllers[side].updateButtonValue("trigger", value),
};
