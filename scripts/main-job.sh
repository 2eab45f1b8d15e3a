#!/usr/bin/env bash
# The main job on a built tree: the world server on its embedded default world, on loopback
# (TCP and UDP port 7777), keeping the world's state across restarts in vworld-default.state.db
# in the working directory (with --world FILE: FILE's stem + .state.db beside it; --db PATH
# elsewhere; --no-db to start afresh every time). The web client, metrics and health on HTTP
# 127.0.0.1:8080 (open http://127.0.0.1:8080/ in a browser; --http-port PORT for another port,
# --http-bind ADDR for another address). Extra arguments go to vwserver (see `vwserver --help`),
# e.g. --world FILE, --bind-all, --tick-rate 90. Stop it with Ctrl-C (SIGINT) or SIGTERM.
set -euo pipefail
build=${1:-build/release}
shift || true
http=(--http-port 8080)
for a in "$@"; do
  [[ $a == --http-port || $a == --http-port=* ]] && http=()
done
exec "$build/server/vwserver" "${http[@]}" "$@"
