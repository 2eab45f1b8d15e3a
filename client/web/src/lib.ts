// What the node tests import (no DOM, no libsodium): the decoder, the interpolation buffer, the
// matrices.
export * from "./codec.js";
export * from "./interpolation.js";
export * from "./view.js";
export * from "./xr.js";
