#!/usr/bin/env bash
# Capacity curve: scripts/load-test.sh for each bot count, world and interest-management setting,
# one markdown table row per run (docs/PERFORMANCE.md). Builds nothing; needs python3 to read
# the bots' JSON reports. Each run is bounded (DURATION seconds of bots plus start and stop).
#
#   bash scripts/capacity.sh build/release                          # 100 200 400 800, both worlds
#   COUNTS="50 100" WORLDS=default MODES=on DURATION=10 bash scripts/capacity.sh build/release
#   PIN=1 COUNTS="100 250 500 1000 1500" WORLDS=default MODES=on DURATION=20 \
#     bash scripts/capacity.sh build/release   # the server on CPU 0, the bots on CPU 1
# PIN, TCP_PORT, UDP_PORT and OPEN pass through to load-test.sh. "CPU per client per tick" is the
# server's CPU time over the run divided by its pumps (60 Hz times the time dilation) and clients.
set -uo pipefail

BUILD=${1:?usage: capacity.sh BUILD_DIR}
COUNTS=${COUNTS:-"100 200 400 800"}
WORLDS=${WORLDS:-"default large"}
MODES=${MODES:-"on off"}
DURATION=${DURATION:-15}
OUT=$(mktemp -d /tmp/vw-capacity.XXXXXX)

echo "| world | interest | bots | joined / dropped | tick p50 / worst p99 | late ticks | dilation | snapshots/s | pose age p99 | down per bot (mean / max) | server CPU | CPU per client per tick | vwbots CPU |"
echo "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"
for world in $WORLDS; do
  for mode in $MODES; do
    for n in $COUNTS; do
      args="--scene $world"
      [[ "$mode" == off ]] && args="$args --no-interest"
      log="$OUT/$world-$mode-$n.log"
      SERVER_ARGS="$args" BOTS="$n" DURATION="$DURATION" MAX_P99_MS=100000 \
        bash "$(dirname "$0")/load-test.sh" "$BUILD" >"$log" 2>&1
      report=$(grep -o '/tmp/vw-load-test[^ ]*/report.json' "$log" | head -1)
      python3 - "$world" "$mode" "$n" "$log" "$report" <<'EOF'
import json, re, sys
world, mode, n, log, report = sys.argv[1:6]
text = open(log).read()
stats = re.findall(r"tick p50 ([\d.]+) ms p99 ([\d.]+) ms .*?, (\d+) late", text)
dil = re.findall(r"time dilation ([\d.]+)", text)
cpu = re.search(r"server CPU over the bots' run: (\d+)%", text)
bots_cpu = re.search(r"vwbots CPU over its run: (\d+)%", text)
try:
    r = json.load(open(report))
except Exception:
    print(f"| {world} | {mode} | {n} | (no report: see {log}) |")
    sys.exit(0)
p50 = stats[-1][0] if stats else "?"
p99 = max((float(s[1]) for s in stats), default=0)
late = stats[-1][2] if stats else "?"
# Dilation: the mean of the stats lines after the first (the ramp), else the last.
d = [float(x) for x in dil[1:]] or [float(x) for x in dil[-1:]] or [1.0]
dilation = sum(d) / len(d)
per_tick = "?"
if cpu and r["joined"] > 0:
    per_tick = f"{int(cpu.group(1)) / 100 / (60 * dilation) / r['joined'] * 1e6:.0f} us"
print(f"| {world} | {mode} | {n} | {r['joined']} / {r['dropped']} | {p50} / {p99:.1f} ms | {late} | "
      f"{dilation:.2f} | {r['snapshots_per_s']['mean']:.1f} | {r['pose_age_ms']['p99']:.0f} ms | "
      f"{r['kbps_down']['mean']:.0f} / {r['kbps_down']['max']:.0f} kbit/s | "
      f"{cpu.group(1) if cpu else '?'}% | {per_tick} | {bots_cpu.group(1) if bots_cpu else '?'}% |")
EOF
    done
  done
done
echo "(logs in $OUT)"
