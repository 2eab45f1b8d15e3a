#!/usr/bin/env bash
# ThreadSanitizer run of the threaded parts: builds vw_tests (and the binaries its process tests
# start) with the `tsan` preset (build/tsan) and runs the tests that start the server's network
# thread and tick pump in-process (ServerE2E, MetricsHttp), the client's transport
# (ClientConnection) and the bots process against an in-process server (ClientBots: vwbots built
# with TSan too, so its I/O threads are checked).
#
#   bash scripts/tsan.sh
#   TSAN_TESTS='^ServerE2E\.' bash scripts/tsan.sh
set -euo pipefail
cd "$(dirname "$0")/.."
TESTS=${TSAN_TESTS:-'^(ServerE2E|MetricsHttp|ClientConnection|ClientBots)\.'}
jobs=$(nproc 2>/dev/null || echo 2)

cmake --preset tsan >/dev/null
cmake --build --preset tsan -j "$jobs" --target vw_tests
# halt_on_error: the first race fails its test (and a child process exits non-zero).
TSAN_OPTIONS="halt_on_error=1 second_deadlock_stack=1 ${TSAN_OPTIONS:-}" \
  ctest --preset tsan -j "$jobs" --timeout 300 -R "$TESTS"
