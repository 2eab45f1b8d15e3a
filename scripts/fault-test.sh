#!/usr/bin/env bash
# Fault test on loopback (this kernel has no `tc netem`): vwserver on the default world, vwrelay
# in front of it with UDP loss, delay, jitter, reordering and duplication and a TCP delay, and
# vwbots through the relay. Checks from the bots' report that every bot joined, none dropped,
# the slowest bot's snapshot rate is above MIN_SNAPSHOT_RATE and the pose age p99 is below
# MAX_P99_MS (figures and why these thresholds: docs/PERFORMANCE.md, "Fault test"). Same
# structure as load-test.sh; builds nothing.
#
#   bash scripts/fault-test.sh build/ci                    # 30 bots, 20 s, 20 % loss, 100 ms
#   LOSS=0.3 DELAY_MS=150 BOTS=50 bash scripts/fault-test.sh build/ci
#
# The server listens on 127.0.0.1, the relay on 127.0.0.2 with the same port numbers, so the UDP
# port the server names in Welcome reaches the relay.
set -euo pipefail

BUILD=${1:?usage: fault-test.sh BUILD_DIR}
BOTS=${BOTS:-30}
DURATION=${DURATION:-20}
RATE=${RATE:-60}
LOSS=${LOSS:-0.2}
DELAY_MS=${DELAY_MS:-100}
JITTER_MS=${JITTER_MS:-10}
REORDER=${REORDER:-0.1}
REORDER_MS=${REORDER_MS:-30}
DUPLICATE=${DUPLICATE:-0.05}
TCP_DELAY_MS=${TCP_DELAY_MS:-100}
SEED=${SEED:-1}
MIN_SNAPSHOT_RATE=${MIN_SNAPSHOT_RATE:-35}
MAX_P99_MS=${MAX_P99_MS:-250}
TCP_PORT=${TCP_PORT:-28777}
UDP_PORT=${UDP_PORT:-28778}
RELAY_HOST=${RELAY_HOST:-127.0.0.2}
SERVER_BIN="$BUILD/server/vwserver"
BOTS_BIN="$BUILD/client/vwbots"
RELAY_BIN="$BUILD/tests/vwrelay"
for b in "$SERVER_BIN" "$BOTS_BIN" "$RELAY_BIN"; do
  [[ -x "$b" ]] || { echo "fault-test: $b not found: build the vwserver, vwbots and vwrelay targets" >&2; exit 1; }
done

WORK=$(mktemp -d /tmp/vw-fault-test.XXXXXX)
SERVER_LOG="$WORK/server.log"
RELAY_LOG="$WORK/relay.log"
REPORT="$WORK/report.json"
SERVER_PID=""
RELAY_PID=""
stop_pid() {  # SIGTERM, 5 s, then SIGKILL
  local pid=$1
  [[ -n "$pid" ]] && kill -0 "$pid" 2>/dev/null || return 0
  kill -TERM "$pid" 2>/dev/null || true
  for _ in $(seq 50); do kill -0 "$pid" 2>/dev/null || return 0; sleep 0.1; done
  kill -KILL "$pid" 2>/dev/null || true
}
cleanup() {
  stop_pid "$RELAY_PID"
  stop_pid "$SERVER_PID"
}
trap cleanup EXIT INT TERM

wait_for() {  # wait_for LOG PATTERN PID NAME: at most 20 s
  for _ in $(seq 200); do
    grep -q "$2" "$1" 2>/dev/null && return 0
    kill -0 "$3" 2>/dev/null || { echo "fault-test: $4 exited:" >&2; cat "$1" >&2; exit 1; }
    sleep 0.1
  done
  echo "fault-test: $4 not listening after 20 s" >&2
  cat "$1" >&2
  exit 1
}

"$SERVER_BIN" --tcp-port "$TCP_PORT" --udp-port "$UDP_PORT" --max-clients $((BOTS + 16)) \
  --stats-interval 5 --timeout 10 >"$SERVER_LOG" 2>&1 &
SERVER_PID=$!
wait_for "$SERVER_LOG" "TCP 127.0.0.1:$TCP_PORT" "$SERVER_PID" vwserver

"$RELAY_BIN" --listen "$RELAY_HOST" --tcp-port "$TCP_PORT" --udp-port "$UDP_PORT" \
  --server 127.0.0.1 --server-tcp-port "$TCP_PORT" --server-udp-port "$UDP_PORT" \
  --loss "$LOSS" --delay-ms "$DELAY_MS" --jitter-ms "$JITTER_MS" --reorder "$REORDER" \
  --reorder-ms "$REORDER_MS" --duplicate "$DUPLICATE" --tcp-delay-ms "$TCP_DELAY_MS" \
  --seed "$SEED" --duration $((DURATION + 90)) >"$RELAY_LOG" 2>&1 &
RELAY_PID=$!
wait_for "$RELAY_LOG" "vwrelay: TCP" "$RELAY_PID" vwrelay

echo "fault-test: $BOTS bots for $DURATION s through $RELAY_HOST: UDP loss $LOSS, delay $DELAY_MS ms" \
  "+ jitter $JITTER_MS ms, reorder $REORDER (+$REORDER_MS ms), duplicate $DUPLICATE; TCP delay $TCP_DELAY_MS ms"
set +e
timeout $((DURATION + 60)) "$BOTS_BIN" --server "$RELAY_HOST:$TCP_PORT" --bots "$BOTS" \
  --duration "$DURATION" --rate "$RATE" --max-drops 0 --max-p99-ms "$MAX_P99_MS" \
  --min-snapshot-rate "$MIN_SNAPSHOT_RATE" --report "$REPORT"
BOTS_STATUS=$?
set -e

echo "--- report (without per_bot): $REPORT"
python3 -c 'import json,sys; r=json.load(open(sys.argv[1])); r.pop("per_bot",None); print(json.dumps(r,indent=2))' "$REPORT" 2>/dev/null || cat "$REPORT"
echo "--- server stats lines"
grep "stats:" "$SERVER_LOG" || true
stop_pid "$RELAY_PID"
wait "$RELAY_PID" 2>/dev/null || true
RELAY_PID=""
echo "--- relay counts"
tail -1 "$RELAY_LOG"
stop_pid "$SERVER_PID"
SERVER_STATUS=0
wait "$SERVER_PID" || SERVER_STATUS=$?
SERVER_PID=""
echo "--- vwserver exit status $SERVER_STATUS, vwbots exit status $BOTS_STATUS"
[[ "$SERVER_STATUS" -eq 0 ]] || { echo "fault-test: vwserver did not exit 0 on SIGTERM" >&2; tail -20 "$SERVER_LOG" >&2; exit 1; }
# The relay must really have dropped and duplicated (else the test proves nothing).
python3 - "$RELAY_LOG" "$LOSS" <<'PY' || exit 1
import json, sys
last = open(sys.argv[1]).read().strip().splitlines()[-1]
try:
    c = json.loads(last)
except ValueError:
    sys.exit(f"fault-test: the relay printed no counts (did it exit on SIGTERM?); its last line: {last}")
loss = float(sys.argv[2])
for d in ("udp_up", "udp_down"):
    s = c[d]
    if s["sent"] == 0:
        sys.exit(f"fault-test: the relay forwarded no {d} datagrams")
    seen = s["lost"] / s["sent"]
    if loss > 0 and abs(seen - loss) > 0.05:
        sys.exit(f"fault-test: the relay lost {seen:.3f} of {d}, not about {loss}")
    print(f"fault-test: relay {d}: {s['sent']} datagrams, {100 * seen:.1f} % lost, {s['duplicated']} duplicated")
PY
if ! grep -Eq "\"joined\": $BOTS,?$" "$REPORT"; then
  echo "fault-test: not every one of the $BOTS bots joined" >&2
  exit 1
fi
exit "$BOTS_STATUS"
