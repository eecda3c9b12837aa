#!/usr/bin/env bash
# Installs everything hygipo needs on Debian 12 and builds it.
#   Debian packages: compiler, CMake, Eigen, OpenBLAS, GoogleTest, Google Benchmark, CLI11,
#   nlohmann-json, pybind11, and python3-torch (1.13, CPU) for the PPO baseline.
#   Python virtualenv .venv (Debian's python3, with its system packages visible for torch and
#   numpy): python/requirements.txt (proxsuite headers via cmeel for the tests' reference QP
#   solver, matplotlib, gymnasium, pytest, …) and stable-baselines3 2.4.1 with --no-deps
#   (Debian's torch reports a pre-release version that pip's resolver rejects).
#   The checkout's python/ directory is registered in the venv, so `import hygipo` works.
#   .venv-crazyflow: crazyflow and its JAX/MuJoCo stack (python/requirements-crazyflow.txt),
#   the environment of the crazyflow real system (configs/crazyflow_*.json, docs/crazyflow.md).
# Usage: scripts/setup.sh [--no-build]
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$here"

apt_packages=(build-essential cmake ninja-build pkg-config libeigen3-dev libopenblas-dev
  libgtest-dev libgmock-dev libbenchmark-dev libcli11-dev nlohmann-json3-dev libcereal-dev
  python3-venv python3-dev pybind11-dev python3-numpy python3-torch)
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
if [ -f "$venv/pyvenv.cfg" ] && ! grep -q "include-system-site-packages = true" "$venv/pyvenv.cfg"; then
  echo "[setup] recreating $venv with system site packages (Debian's torch)"
  rm -rf "$venv"
fi
if [ ! -x "$venv/bin/python" ]; then
  echo "[setup] creating $venv"
  /usr/bin/python3 -m venv --system-site-packages "$venv"
fi
pip=("$venv/bin/python" -m pip install -q --disable-pip-version-check)
"${pip[@]}" -r "$here/python/requirements.txt"
"${pip[@]}" --no-deps stable-baselines3==2.4.1
site="$("$venv/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
echo "$here/python" > "$site/hygipo-checkout.pth"

# crazyflow (an independent Crazyflie simulator, JAX + MuJoCo) as a real system runs in an
# environment of its own: it needs NumPy 2, .venv keeps NumPy 1 for Debian's torch.
# HYGIPO_NO_CRAZYFLOW=1 skips it (its tests are then skipped, configs/crazyflow_*.json fail).
if [ "${HYGIPO_NO_CRAZYFLOW:-0}" != "1" ]; then
  cf_venv="$here/.venv-crazyflow"
  [ -x "$cf_venv/bin/python" ] || { echo "[setup] creating $cf_venv"; /usr/bin/python3 -m venv "$cf_venv"; }
  "$cf_venv/bin/python" -m pip install -q --disable-pip-version-check \
    -r "$here/python/requirements-crazyflow.txt"
  cf_site="$("$cf_venv/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
  echo "$here/python" > "$cf_site/hygipo-checkout.pth"
fi

if [ "${1:-}" != "--no-build" ]; then
  cmeel_prefix="$("$venv/bin/python" -m cmeel cmake)"
  cmake -S "$here" -B "$here/build" -G Ninja -DCMAKE_BUILD_TYPE=Release \
    -DCMAKE_PREFIX_PATH="$cmeel_prefix" -DHYGIPO_PYTHON="$venv/bin/python" \
    -DPython_EXECUTABLE="$venv/bin/python" >/dev/null
  cmake --build "$here/build" -j "$(nproc)"
fi
