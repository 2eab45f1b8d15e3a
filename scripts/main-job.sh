#!/usr/bin/env bash
# The main job on a built tree: the world server on its embedded default world, on loopback
# (TCP and UDP port 7777). Extra arguments go to vwserver (see `vwserver --help`), e.g.
# --world FILE, --bind-all, --tick-rate 90. Stop it with Ctrl-C (SIGINT) or SIGTERM.
set -euo pipefail
build=${1:-build/release}
shift || true
exec "$build/server/vwserver" "$@"
