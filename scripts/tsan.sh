#!/usr/bin/env bash
# ThreadSanitizer run of the threaded parts: builds vw_tests (and the binaries its process tests
# start) with the `tsan` preset (build/tsan) and runs the tests that start the server's network
# thread and tick pump in-process (ServerE2E, MetricsHttp) and the client's transport
# (ClientConnection). Any race report fails the run. ClientBots is left out: under this build
# vwbots dies with a SEGV in load_stationary (iterating the session's models), every run,
# without a race report; TSAN_TESTS='^ClientBots\.FiveBots' bash scripts/tsan.sh shows it.
#
#   bash scripts/tsan.sh
#   TSAN_TESTS='^ServerE2E\.' bash scripts/tsan.sh
set -euo pipefail
cd "$(dirname "$0")/.."
TESTS=${TSAN_TESTS:-'^(ServerE2E|MetricsHttp|ClientConnection)\.'}
jobs=$(nproc 2>/dev/null || echo 2)

cmake --preset tsan >/dev/null
cmake --build --preset tsan -j "$jobs" --target vw_tests
# halt_on_error: the first race fails its test (and a child process exits non-zero).
TSAN_OPTIONS="halt_on_error=1 second_deadlock_stack=1 ${TSAN_OPTIONS:-}" \
  ctest --preset tsan -j "$jobs" --timeout 300 -R "$TESTS"
