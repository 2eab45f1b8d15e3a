#!/usr/bin/env bash
# Runs docs/OPERATIONS.md "Starting three regions by hand" as a person would: its five ```sh
# blocks, read from the file, in order, with ports of this run's choosing (free loopback ports
# instead of 4222, 7701-7704, 9101-9104) and a directory of its own instead of /tmp/vw-regions,
# and checks what the text says happens: each region logs its share of the world, the walker is
# redirected from west into centre, the standby claims west within 5 s of the kill and the client
# and the bots standing in west reconnect to it through the directory.
#
#   scripts/regions-walkthrough.sh [BUILD_DIR]     (default build/ci; exit 77: no nats-server)
#
# Bounded (about 25 s; each wait has its own limit) and stops only the processes it started.
set -euo pipefail

root=$(cd "$(dirname "$0")/.." && pwd)
build=$(cd "${1:-$root/build/ci}" && pwd)
doc=$root/docs/OPERATIONS.md
cd "$root"

nats=$(command -v nats-server || true)
[ -x "$nats" ] || nats=/usr/sbin/nats-server
if [ ! -x "$nats" ]; then
  echo "regions-walkthrough: skipped: nats-server is not installed (scripts/install-deps.sh)"
  exit 77
fi
for tool in server/vwserver client/vwclient client/vwbots; do
  [ -x "$build/$tool" ] || { echo "regions-walkthrough: $build/$tool is not built" >&2; exit 2; }
done

run=$(mktemp -d /tmp/vw-walkthrough.XXXXXX)
fail() {
  echo "regions-walkthrough: FAILED: $*" >&2
  for f in "$run"/*.log; do echo "---- $f (last lines)" >&2; tail -n 15 "$f" >&2; done
  exit 1
}
# Only what this run started: the PIDs its blocks wrote into $run.
cleanup() {
  for f in "$run"/*.pid; do
    [ -f "$f" ] || continue
    pid=$(cat "$f")
    [ "$(basename "$f")" = nats.pid ] && continue
    kill "$pid" 2> /dev/null || true
  done
  sleep 0.5
  [ -f "$run/nats.pid" ] && kill "$(cat "$run/nats.pid")" 2> /dev/null || true
  rm -rf "$run"
}
trap cleanup EXIT

# Nine free loopback ports (bound and released at once; a clash fails the run, it does not hang).
read -r -a ports <<< "$(python3 "$root/scripts/free-ports.py" 9)"

# The section's ```sh blocks, numbered from 1, with this run's ports, directory and build.
blocks=$run/blocks
mkdir -p "$blocks"
awk -v dir="$blocks" '
  /^### Starting three regions by hand/ { on = 1; next }
  on && /^\*\*An authenticated bus\.\*\*/ { on = 0 }
  on && /^```sh$/ { n++; inblock = 1; next }
  on && inblock && /^```$/ { inblock = 0; next }
  on && inblock { print > (dir "/" n ".sh") }
' "$doc"
[ "$(ls "$blocks" | wc -l)" -eq 5 ] ||
  fail "$doc: expected 5 sh blocks in \"Starting three regions by hand\", found $(ls "$blocks" | wc -l)"
subst="s/\\b4222\\b/${ports[0]}/g"
for i in 1 2 3 4; do
  subst+=";s/\\b770$i\\b/${ports[$i]}/g;s/\\b910$i\\b/${ports[$((i + 4))]}/g"
done
subst+=";s|/tmp/vw-regions|$run|g;s|build/ci/|$build/|g"
for f in "$blocks"/*.sh; do sed -i "$subst" "$f"; done
http() { echo "${ports[$(($1 + 4))]}"; }  # the HTTP port of region server 1..4
tcp() { echo "${ports[$1]}"; }

# Each block runs in this shell (its `&` jobs and `$run` stay ours), bounded by the waits below.
step() {
  echo "== block $1"
  # shellcheck disable=SC1090
  source "$blocks/$1.sh"
}
now_ms() { echo $(($(date +%s%N) / 1000000)); }
wait_for() {  # SECONDS DESCRIPTION COMMAND...: polls every 0.1 s
  local limit=$1 what=$2
  shift 2
  local deadline=$(($(now_ms) + limit * 1000))
  until "$@"; do
    [ "$(now_ms)" -lt $deadline ] || fail "$what: not within $limit s"
    sleep 0.1
  done
}
metric() {  # HTTP_PORT NAME: the value of a vw_region_ metric
  curl -s "localhost:$1/metrics" | awk -v m="$2" '$1 ~ "^" m "[{]" { print $2 }'
}

start=$SECONDS
# 1: each region logs its share; the shares add up to the world's movable models.
step 1
total=0
for name in west centre east; do
  line=$(grep -h "movable models are this region's" "$run/$name.log") ||
    fail "region $name did not log its share"
  echo "$line"
  share=$(sed -E "s/.*region $name: ([0-9]+) of the world's ([0-9]+) movable.*/\\1/" <<< "$line")
  world=$(sed -E "s/.*of the world's ([0-9]+) movable.*/\\1/" <<< "$line")
  total=$((total + share))
done
[ "$total" -eq "$world" ] || fail "the regions' shares add up to $total, not the world's $world"

# 2: the walker is redirected from west to centre, and west counts it.
step 2
grep -q "redirected to 127.0.0.1:$(tcp 2)" "$run/walker.log" ||
  fail "the walker was not redirected to centre (127.0.0.1:$(tcp 2))"
redirected=$(metric "$(http 1)" vw_region_avatars_redirected_total)
[ "${redirected:-0}" -ge 1 ] || fail "west's vw_region_avatars_redirected_total is ${redirected:-none}"
echo "walker redirected west -> centre; west's vw_region_avatars_redirected_total $redirected"

# 3: the standby watches and the client standing in west streams (before the kill).
step 3
wait_for 10 "the standby watching" grep -q "standby: watching" "$run/standby.log"
wait_for 15 "the client standing in west joining" grep -q "joined" "$run/stayer.log"
wait_for 15 "the bots in west joining" bash -c \
  "curl -s localhost:$(http 1)/metrics | grep -Eq '^vw_clients [3-9]'"
wait_for 5 "west's first checkpoint" test -f "$run/large-3.west.state.db"

# 4: the standby claims west within 5 s and the standing client reconnects to it.
killed=$(now_ms)  # block 4 kills at once, then waits 4 s for the directory
step 4
wait_for 5 "the standby claiming west" grep -q "region west lapsed.*claimed it" "$run/standby.log"
# When, by the standby's own log line ([YYYY-MM-DD HH:MM:SS.mmm], local time).
stamp=$(grep -m1 "region west lapsed.*claimed it" "$run/standby.log" | sed -E 's/^\[([^]]+)\].*/\1/')
claimed=$(($(date -d "$stamp" +%s%3N) - killed))
[ "$claimed" -le 5000 ] || fail "the standby claimed west $claimed ms after the kill (over 5 s)"
wait_for 10 "the standby serving west" bash -c \
  "curl -s localhost:$(http 2)/directory | grep -q '\"address\":\"127.0.0.1:$(tcp 4)\"'"
wait_for 15 "the client in west reconnecting" \
  grep -q "reconnected through the directory to 127.0.0.1:$(tcp 4)" "$run/stayer.log"
grep -h "persistence\|claimed it\|movable models" "$run/standby.log"
echo "standby claimed west $claimed ms after the kill (its log's time); the client reconnected"
bots_pid=$(cat "$run/bots.pid")
wait_for 20 "vwbots ending (its --duration)" bash -c "! kill -0 $bots_pid 2> /dev/null"
wait "$bots_pid" || fail "vwbots failed (exit $?): $(grep -E 'threshold|dropped|failed' "$run/bots.log")"
grep -E "directory reconnects +2$" "$run/bots.log" ||
  fail "the bots did not both come back through the directory"

# 5: stop them all (the trap also stops whatever a failing step left).
step 5
echo "regions-walkthrough: passed in $((SECONDS - start)) s"
