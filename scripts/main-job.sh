#!/usr/bin/env bash
# The main job on a built tree: the world on its embedded default world.
# Until the world server (vwserver) exists, this steps the default world offline for 10 s of
# simulated time and prints its summary; extra arguments go to `vwsim run`.
set -euo pipefail
build=${1:-build/release}
shift || true
exec "$build/sim/vwsim" run --ticks 600 "$@"
