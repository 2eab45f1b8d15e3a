#!/usr/bin/env bash
# Installs, from Debian 12's packages, everything the build, the tests and the benchmarks need,
# from the compiler up. Idempotent: when every package is already present it changes nothing
# and needs no network. Run as root (or with sudo).
set -euo pipefail

PACKAGES=(
  # toolchain
  g++ cmake ninja-build pkg-config git ca-certificates
  # test and benchmark frameworks
  googletest libgtest-dev libgmock-dev libbenchmark-dev
  # libraries of the project
  libglm-dev libembree-dev libtbb-dev libasio-dev libflatbuffers-dev flatbuffers-compiler
  libspdlog-dev libfmt-dev libcli11-dev libtinygltf-dev nlohmann-json3-dev libstb-dev
  libsqlite3-dev sqlite3 libsodium-dev
  # region servers (docs/OPERATIONS.md, "Regions"): the NATS C client and the NATS server the
  # region tests start on loopback
  libnats-dev nats-server
  # the peer the benchmarks measure against (benchmarks only)
  libbullet-dev
  # formatting check, and what the network tests use to make their own namespaces
  clang-format iproute2 procps
  # the fuzz preset: clang++ (Debian 12's clang is 14) and libFuzzer (scripts/fuzz.sh)
  clang clang-14 libfuzzer-14-dev
  # the web client's browser tests (ctest -L web): headless chromium with software WebGL
  chromium
)
# The web client builds through npm (client/web): Debian's nodejs and npm, unless a node with npm
# is already on PATH (a newer one from elsewhere is fine: the lockfile pins the packages).
if ! command -v npm >/dev/null 2>&1; then
  PACKAGES+=(nodejs npm)
fi

missing=()
for p in "${PACKAGES[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
    missing+=("$p")
  fi
done

if ((${#missing[@]} == 0)); then
  echo "install-deps: all ${#PACKAGES[@]} packages already installed"
  exit 0
fi

SUDO=""
if [[ $(id -u) -ne 0 ]]; then SUDO="sudo"; fi
echo "install-deps: installing ${missing[*]}"
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -q
$SUDO apt-get install -y -q --no-install-recommends "${missing[@]}"
