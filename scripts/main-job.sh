#!/usr/bin/env bash
# The main job on a built tree: the world server on its embedded default world, on loopback
# (TCP and UDP port 7777), keeping the world's state across restarts in vworld-default.state.db
# in the working directory (with --world FILE: FILE's stem + .state.db beside it; --db PATH
# elsewhere; --no-db to start afresh every time). Metrics and health with --http-port PORT, on
# 127.0.0.1 unless --http-bind ADDR. Extra arguments go to vwserver (see `vwserver --help`),
# e.g. --world FILE, --bind-all, --tick-rate 90. Stop it with Ctrl-C (SIGINT) or SIGTERM.
set -euo pipefail
build=${1:-build/release}
shift || true
exec "$build/server/vwserver" "$@"
