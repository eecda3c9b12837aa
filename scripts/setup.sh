#!/usr/bin/env bash
# Installs everything hygipo needs on Debian 12 and builds it.
#   Debian packages: compiler, CMake, Eigen, OpenBLAS, GoogleTest, Google Benchmark, CLI11, nlohmann-json.
#   Python virtualenv .venv (Debian's python3): proxsuite (header-only dense QP, found through cmeel),
#   numpy and matplotlib for plots.
# Usage: scripts/setup.sh [--no-build]
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$here"

apt_packages=(build-essential cmake ninja-build pkg-config libeigen3-dev libopenblas-dev
  libgtest-dev libgmock-dev libbenchmark-dev libcli11-dev nlohmann-json3-dev libcereal-dev
  python3-venv python3-dev)
missing=()
for p in "${apt_packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  sudo_cmd=""; [ "$(id -u)" -ne 0 ] && sudo_cmd="sudo"
  echo "[setup] apt-get install ${missing[*]}"
  $sudo_cmd apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo_cmd apt-get install -y -qq "${missing[@]}" >/dev/null
fi

venv="$here/.venv"
if [ ! -x "$venv/bin/python" ]; then
  echo "[setup] creating $venv"
  /usr/bin/python3 -m venv "$venv"
fi
"$venv/bin/python" -m pip install -q --disable-pip-version-check -r "$here/python/requirements.txt"

if [ "${1:-}" != "--no-build" ]; then
  cmeel_prefix="$("$venv/bin/python" -m cmeel cmake)"
  cmake -S "$here" -B "$here/build" -G Ninja -DCMAKE_BUILD_TYPE=Release \
    -DCMAKE_PREFIX_PATH="$cmeel_prefix" -DHYGIPO_PYTHON="$venv/bin/python" >/dev/null
  cmake --build "$here/build" -j "$(nproc)"
fi
