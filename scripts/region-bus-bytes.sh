#!/usr/bin/env bash
# The bus bytes three region servers publish (docs/OPERATIONS.md "Bus costs, measured"):
# docs/regions/large-3.json on loopback, optionally with BOTS vwbots on centre, the
# vw_region_bus_bytes_out_total of the three summed over 10 s, 4 s after they serve. Reported,
# not asserted; about 20 s. Stops only the processes it started.
#
#   scripts/region-bus-bytes.sh [VWSERVER] [BOTS]   (default build/ci/server/vwserver, 0 bots)
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
server=${1:-$root/build/ci/server/vwserver}
bots=${2:-0}
vwbots=$root/build/ci/client/vwbots
nats=$(command -v nats-server || echo /usr/sbin/nats-server)
[ -x "$nats" ] || { echo "region-bus-bytes: nats-server is not installed" >&2; exit 2; }
[ -x "$server" ] || { echo "region-bus-bytes: $server is not built" >&2; exit 2; }

run=$(mktemp -d /tmp/vw-bus-bytes.XXXXXX)
pids=()
cleanup() {
  for p in "${pids[@]}"; do kill "$p" 2> /dev/null || true; done
  sleep 1
  [ -n "${nats_pid:-}" ] && kill "$nats_pid" 2> /dev/null || true
  rm -rf "$run"
}
trap cleanup EXIT
read -r -a ports <<< "$(python3 "$root/scripts/free-ports.py" 7)"
"$nats" -js -a 127.0.0.1 -p "${ports[0]}" -sd "$run/js" > "$run/nats.log" 2>&1 &
nats_pid=$!
i=1
for name in west centre east; do
  "$server" --regions "$root/docs/regions/large-3.json" --region "$name" \
    --nats "nats://127.0.0.1:${ports[0]}" --tcp-port "${ports[$i]}" --udp-port "${ports[$i]}" \
    --http-port "${ports[$((i + 3))]}" --no-db > "$run/$name.log" 2>&1 &
  pids+=($!)
  i=$((i + 1))
done
for h in "${ports[@]:4:3}"; do
  for _ in $(seq 300); do curl -sf "localhost:$h/healthz" > /dev/null && break; sleep 0.2; done
done
if [ "$bots" -gt 0 ]; then
  "$vwbots" --server "127.0.0.1:${ports[2]}" --bots "$bots" --duration 16 > "$run/bots.log" 2>&1 &
  pids+=($!)
fi
sleep 4
total() {
  for h in "${ports[@]:4:3}"; do curl -s "localhost:$h/metrics"; done |
    awk '/^vw_region_bus_bytes_out_total/ { s += $2 } END { printf "%.0f", s }'
}
a=$(total)
t0=$(date +%s%N)
sleep 10
b=$(total)
t1=$(date +%s%N)
for h in "${ports[@]:4:3}"; do curl -s "localhost:$h/metrics" | grep '^vw_region_ghosts'; done
echo "bus bytes out, three regions, $bots bots: $(((b - a) * 1000000000 / (t1 - t0))) B/s"
