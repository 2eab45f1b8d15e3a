#!/usr/bin/env bash
# Builds the libFuzzer targets (the `fuzz` preset: clang, ASan + UBSan, build/fuzz) and runs each
# for a bounded time from its committed seed corpus (fuzz/corpus/<target>/). New inputs go to a
# temporary directory, so the committed corpus does not change. Fails on any crash, leak,
# timeout or out-of-memory; the input is saved in build/fuzz/artifacts/ (add it to
# fuzz/regressions/<target>/: tests/test_fuzz_regressions.cpp replays it). Prints execs per target.
#
#   bash scripts/fuzz.sh                       # every target, 20 s each
#   FUZZ_TIME=300 bash scripts/fuzz.sh frames  # one target, 5 minutes
#   bash scripts/fuzz.sh --corpus              # regenerate fuzz/corpus/ (encoders + tests/data)
set -euo pipefail
cd "$(dirname "$0")/.."

TIME=${FUZZ_TIME:-20}         # seconds per target
RSS_MB=${FUZZ_RSS_MB:-2048}   # per process; more is a failure (out-of-memory)
TIMEOUT=${FUZZ_TIMEOUT:-10}   # seconds for one input; more is a failure (a hang)
ALL=(frames envelope datagram snapshot pose_codec token channel websocket slot client_session http world_file obj gltf)
jobs=$(nproc 2>/dev/null || echo 2)

cmake --preset fuzz >/dev/null
cmake --build --preset fuzz -j "$jobs"
BIN=build/fuzz/fuzz

if [[ ${1:-} == --corpus ]]; then
  rm -rf fuzz/corpus
  "$BIN/fuzz_make_corpus" fuzz/corpus tests/data
  exit 0
fi
TARGETS=("$@")
((${#TARGETS[@]})) || TARGETS=("${ALL[@]}")

ARTIFACTS=build/fuzz/artifacts
mkdir -p "$ARTIFACTS"
WORK=$(mktemp -d /tmp/vw-fuzz.XXXXXX)
trap 'rm -rf "$WORK"' EXIT
failed=()
summary=()
for t in "${TARGETS[@]}"; do
  [[ -x "$BIN/fuzz_$t" ]] || { echo "fuzz: no target fuzz_$t (targets: ${ALL[*]})" >&2; exit 2; }
  [[ -d "fuzz/corpus/$t" ]] || { echo "fuzz: no seed corpus fuzz/corpus/$t: run bash scripts/fuzz.sh --corpus" >&2; exit 2; }
  mkdir -p "$WORK/$t"
  log="$WORK/$t.log"
  echo "fuzz: $t for $TIME s"
  status=0
  "$BIN/fuzz_$t" -max_total_time="$TIME" -rss_limit_mb="$RSS_MB" -timeout="$TIMEOUT" \
    -print_final_stats=1 -artifact_prefix="$ARTIFACTS/$t-" "$WORK/$t" "fuzz/corpus/$t" >"$log" 2>&1 ||
    status=$?
  execs=$(awk '/stat::number_of_executed_units:/ {print $2}' "$log")
  rate=$(awk '/stat::average_exec_per_sec:/ {print $2}' "$log")
  cov=$( (grep -Eo 'cov: [0-9]+' "$log" || true) | tail -1 | awk '{print $2}')
  if ((status != 0)); then
    failed+=("$t")
    echo "fuzz: $t FAILED (exit $status); the end of its log:" >&2
    grep -E "ERROR|SUMMARY|Test unit written|runtime error|==[0-9]+==" "$log" | head -20 >&2 || true
    tail -5 "$log" >&2
  fi
  summary+=("$(printf '%-16s %12s execs %8s/s  cov %6s  %s' "$t" "${execs:-?}" "${rate:-?}" "${cov:-?}" \
    "$( ((status == 0)) && echo ok || echo FAILED)")")
done
echo "--- fuzz summary (${TIME} s per target, -rss_limit_mb=$RSS_MB, -timeout=$TIMEOUT)"
printf '%s\n' "${summary[@]}"
if ((${#failed[@]})); then
  echo "fuzz: ${#failed[@]} target(s) failed: ${failed[*]} (inputs in $ARTIFACTS/)" >&2
  exit 1
fi
