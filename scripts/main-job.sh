#!/usr/bin/env bash
# The main job on an already built tree: the world on its embedded default world.
# Until the world server exists this runs the offline tools on the geometry core.
set -euo pipefail
build=${1:-build/release}
"$build/sim/vwsim" rotation --ypr 90,30,0 --apply 1,0,0
"$build/client/vwclient" matrices --eye 0,1.7,3 --target 0,1,0 --up 0,1,0 --fov-y 90 \
  --near 0.1 --far 100 --width 1920 --height 1080
