#!/usr/bin/env bash
# Capacity curve: scripts/load-test.sh for each bot count, world and interest-management setting,
# one markdown table row per run (docs/PERFORMANCE.md). Builds nothing; needs python3 to read
# the bots' JSON reports. Each run is bounded (DURATION seconds of bots plus start and stop).
#
#   bash scripts/capacity.sh build/release                          # 100 200 400 800, both worlds
#   COUNTS="50 100" WORLDS=default MODES=on DURATION=10 bash scripts/capacity.sh build/release
set -uo pipefail

BUILD=${1:?usage: capacity.sh BUILD_DIR}
COUNTS=${COUNTS:-"100 200 400 800"}
WORLDS=${WORLDS:-"default large"}
MODES=${MODES:-"on off"}
DURATION=${DURATION:-15}
OUT=$(mktemp -d /tmp/vw-capacity.XXXXXX)

echo "| world | interest | bots | joined / dropped | tick p50 / worst p99 | late ticks | snapshots/s | pose age p99 | down per bot | server CPU |"
echo "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"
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
cpu = re.search(r"server CPU over the bots' run: (\d+)%", text)
try:
    r = json.load(open(report))
except Exception:
    print(f"| {world} | {mode} | {n} | (no report: see {log}) |")
    sys.exit(0)
p50 = stats[-1][0] if stats else "?"
p99 = max((float(s[1]) for s in stats), default=0)
late = stats[-1][2] if stats else "?"
print(f"| {world} | {mode} | {n} | {r['joined']} / {r['dropped']} | {p50} / {p99:.1f} ms | {late} | "
      f"{r['snapshots_per_s']['mean']:.1f} | {r['pose_age_ms']['p99']:.0f} ms | "
      f"{r['kbps_down']['mean']:.0f} kbit/s | {cpu.group(1) if cpu else '?'}% |")
EOF
    done
  done
done
echo "(logs in $OUT)"
