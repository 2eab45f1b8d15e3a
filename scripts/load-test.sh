#!/usr/bin/env bash
# Load test on loopback: starts vwserver from a build directory, runs vwbots against it, prints
# the bots' report and the server's stats lines, stops the server with SIGTERM and checks it
# exits 0. Builds nothing. Exit status: the bots' (non-zero when a threshold is broken), or 1
# when the server failed to start or to stop cleanly.
#
#   bash scripts/load-test.sh build/bots                 # 100 bots, 20 s, 60 Hz
#   BOTS=300 DURATION=30 bash scripts/load-test.sh build/bots
#   SERVER_ARGS="--scene large" BOTS_ARGS="--min-grabs 50" bash scripts/load-test.sh build/bots
#   PIN=1 BOTS=300 MIN_SNAPSHOT_RATE=59.5 MAX_P99_MS=50 MAX_KBPS=256 MAX_LATE=0 \
#     bash scripts/load-test.sh build/bots   # the server on CPU 0, the bots on CPU 1 (taskset)
#
# SERVER_ARGS and BOTS_ARGS (empty by default) are appended to the vwserver and vwbots command
# lines, split at spaces. The server is closed (a fresh key, --auth-key) and every bot joins with
# its own connect token; OPEN=1 runs an open server instead.
set -euo pipefail

BUILD=${1:?usage: load-test.sh BUILD_DIR}
BOTS=${BOTS:-100}
DURATION=${DURATION:-20}
RATE=${RATE:-60}
MAX_P99_MS=${MAX_P99_MS:-250}
MIN_SNAPSHOT_RATE=${MIN_SNAPSHOT_RATE:-}  # vwbots --min-snapshot-rate (the slowest bot)
MAX_KBPS=${MAX_KBPS:-}                    # vwbots --max-kbps (the busiest bot)
MAX_LATE=${MAX_LATE:-}                    # late ticks the server may report over the run
PIN=${PIN:-0}                             # 1: taskset -c 0 vwserver, taskset -c 1 vwbots
TCP_PORT=${TCP_PORT:-27777}
UDP_PORT=${UDP_PORT:-27778}
read -r -a SERVER_EXTRA <<<"${SERVER_ARGS:-}"
read -r -a BOTS_EXTRA <<<"${BOTS_ARGS:-}"
# A load test starts afresh and leaves no database behind, unless SERVER_ARGS names one.
[[ " ${SERVER_ARGS:-} " == *" --db "* || " ${SERVER_ARGS:-} " == *" --no-db "* ]] ||
  SERVER_EXTRA+=(--no-db)
SERVER_BIN="$BUILD/server/vwserver"
BOTS_BIN="$BUILD/client/vwbots"
for b in "$SERVER_BIN" "$BOTS_BIN"; do
  [[ -x "$b" ]] || { echo "load-test: $b not found: build the vwserver and vwbots targets" >&2; exit 1; }
done

SERVER_PIN=() BOTS_PIN=()
if [[ "$PIN" == 1 ]]; then
  command -v taskset >/dev/null || { echo "load-test: PIN=1 needs taskset (util-linux)" >&2; exit 1; }
  SERVER_PIN=(taskset -c 0) BOTS_PIN=(taskset -c 1)
fi
BOTS_LIMITS=()
[[ -n "$MIN_SNAPSHOT_RATE" ]] && BOTS_LIMITS+=(--min-snapshot-rate "$MIN_SNAPSHOT_RATE")
[[ -n "$MAX_KBPS" ]] && BOTS_LIMITS+=(--max-kbps "$MAX_KBPS")

WORK=$(mktemp -d /tmp/vw-load-test.XXXXXX)
SERVER_LOG="$WORK/server.log"
REPORT="$WORK/report.json"
SERVER_PID=""
cleanup() {
  if [[ -n "$SERVER_PID" ]] && kill -0 "$SERVER_PID" 2>/dev/null; then
    kill -TERM "$SERVER_PID" 2>/dev/null || true
    for _ in $(seq 50); do kill -0 "$SERVER_PID" 2>/dev/null || break; sleep 0.1; done
    kill -KILL "$SERVER_PID" 2>/dev/null || true
  fi
}
trap cleanup EXIT INT TERM

AUTH_SERVER=() AUTH_BOTS=()
if [[ "${OPEN:-0}" != 1 ]]; then
  [[ -x "$BUILD/server/vwtoken" ]] || { echo "load-test: $BUILD/server/vwtoken not found" >&2; exit 1; }
  "$BUILD/server/vwtoken" --new-key "$WORK/world.key" 2>/dev/null
  AUTH_SERVER=(--auth-key "$WORK/world.key") AUTH_BOTS=(--auth-key "$WORK/world.key")
fi

${SERVER_PIN[@]+"${SERVER_PIN[@]}"} "$SERVER_BIN" --tcp-port "$TCP_PORT" --udp-port "$UDP_PORT" --max-clients $((BOTS + 16)) \
  --stats-interval 5 --timeout 10 ${AUTH_SERVER[@]+"${AUTH_SERVER[@]}"} \
  ${SERVER_EXTRA[@]+"${SERVER_EXTRA[@]}"} >"$SERVER_LOG" 2>&1 &
SERVER_PID=$!

# Wait (at most 20 s) for "vwserver: ... TCP 127.0.0.1:PORT".
for _ in $(seq 200); do
  grep -q "TCP 127.0.0.1:$TCP_PORT" "$SERVER_LOG" 2>/dev/null && break
  kill -0 "$SERVER_PID" 2>/dev/null || { echo "load-test: vwserver exited:" >&2; cat "$SERVER_LOG" >&2; exit 1; }
  sleep 0.1
done
grep -q "TCP 127.0.0.1:$TCP_PORT" "$SERVER_LOG" || { echo "load-test: vwserver not listening after 20 s" >&2; cat "$SERVER_LOG" >&2; exit 1; }

# The server's CPU time (user + system, clock ticks) over the bots' run: its share of the machine.
cpu_ticks() { awk '{print $14 + $15}' "/proc/$SERVER_PID/stat" 2>/dev/null || echo 0; }
CPU0=$(cpu_ticks)
T0=$(date +%s.%N)
# The bots' own CPU: this shell's children's user + system seconds, before and after (`times`
# run in this shell, not in a pipeline or $(...), whose subshell has no children).
child_cpu() {
  tail -1 "$1" | awk '{ split($1, u, /[ms]/); split($2, s, /[ms]/); printf "%.2f", u[1] * 60 + u[2] + s[1] * 60 + s[2] }'
}
times >"$WORK/times0"
set +e
${BOTS_PIN[@]+"${BOTS_PIN[@]}"} timeout $((DURATION + 60)) "$BOTS_BIN" --server "127.0.0.1:$TCP_PORT" \
  --bots "$BOTS" --duration "$DURATION" --rate "$RATE" --max-drops 0 --max-p99-ms "$MAX_P99_MS" \
  --report "$REPORT" ${BOTS_LIMITS[@]+"${BOTS_LIMITS[@]}"} ${AUTH_BOTS[@]+"${AUTH_BOTS[@]}"} \
  ${BOTS_EXTRA[@]+"${BOTS_EXTRA[@]}"}
BOTS_STATUS=$?
set -e
times >"$WORK/times1"
BOTS_CPU0=$(child_cpu "$WORK/times0") BOTS_CPU1=$(child_cpu "$WORK/times1")
CPU1=$(cpu_ticks)
T1=$(date +%s.%N)
SERVER_CPU=$(awk -v c0="$CPU0" -v c1="$CPU1" -v t0="$T0" -v t1="$T1" -v hz="$(getconf CLK_TCK)" \
  'BEGIN { printf "%.0f", 100 * (c1 - c0) / hz / (t1 - t0) }')

echo "--- report (without per_bot): $REPORT"
python3 -c 'import json,sys; r=json.load(open(sys.argv[1])); r.pop("per_bot",None); print(json.dumps(r,indent=2))' "$REPORT" 2>/dev/null || cat "$REPORT"
echo "--- server stats lines"
grep "stats:" "$SERVER_LOG" || true
echo "--- server CPU over the bots' run: ${SERVER_CPU}% of one core ($(nproc) cores)"
BOTS_CPU=$(awk -v c0="$BOTS_CPU0" -v c1="$BOTS_CPU1" -v t0="$T0" -v t1="$T1" \
  'BEGIN { printf "%.0f", 100 * (c1 - c0) / (t1 - t0) }')
echo "--- vwbots CPU over its run: ${BOTS_CPU}% of one core${PIN:+ (PIN=$PIN)}"

kill -TERM "$SERVER_PID"
SERVER_STATUS=-1
for _ in $(seq 100); do
  if ! kill -0 "$SERVER_PID" 2>/dev/null; then break; fi
  sleep 0.1
done
kill -0 "$SERVER_PID" 2>/dev/null && { echo "load-test: vwserver still running 10 s after SIGTERM: killed" >&2; kill -KILL "$SERVER_PID"; }
if wait "$SERVER_PID"; then SERVER_STATUS=0; else SERVER_STATUS=$?; fi
SERVER_PID=""
echo "--- vwserver exit status $SERVER_STATUS, vwbots exit status $BOTS_STATUS"
if [[ "$SERVER_STATUS" -ne 0 ]]; then
  echo "load-test: vwserver did not exit 0 on SIGTERM" >&2
  tail -20 "$SERVER_LOG" >&2
  exit 1
fi
if [[ -n "$MAX_LATE" ]]; then
  LATE=$(grep -o ', [0-9]* late,' "$SERVER_LOG" | tail -1 | tr -dc '0-9')
  if [[ -z "$LATE" || "$LATE" -gt "$MAX_LATE" ]]; then
    echo "load-test: the server reported ${LATE:-no} late ticks (MAX_LATE=$MAX_LATE)" >&2
    exit 1
  fi
fi
# Every bot joined: the report must say so in so many words, whatever the thresholds said.
if ! grep -Eq "\"joined\": $BOTS,?$" "$REPORT"; then
  echo "load-test: not every one of the $BOTS bots joined" >&2
  exit 1
fi
exit "$BOTS_STATUS"
