#!/usr/bin/env bash
# Fresh-machine set-up: Debian packages, a venv, and the pinned Python set with CPU torch.
# Idempotent: a second run only checks. Usage: scripts/setup.sh [VENV_DIR]
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${1:-.venv}

# open3d needs libusb-1.0 at import time; EGL (software llvmpipe) renders MuJoCo headless.
need=()
ldconfig -p | grep -q "libusb-1.0.so.0" || need+=(libusb-1.0-0)
ldconfig -p | grep -q "libEGL.so.1" || need+=(libegl1 libgl1 libegl-mesa0)
if [ ${#need[@]} -gt 0 ]; then
  echo "[setup] apt-get install ${need[*]}"
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${need[@]}" >/dev/null
fi

stamp="$VENV/.demogen-installed"
if [ -f "$stamp" ] && [ "$stamp" -nt pyproject.toml ] && [ "$stamp" -nt requirements/constraints.txt ] \
  && [ "$stamp" -nt requirements/interop-tools.txt ]; then
  exit 0
fi
[ -x "$VENV/bin/python" ] || python3 -m venv "$VENV"
"$VENV/bin/python" -m pip install -q --upgrade pip
# torch first and pinned: an unpinned torch pulls a multi-GB CUDA build.
"$VENV/bin/python" -m pip install -q torch==2.13.0
"$VENV/bin/python" -m pip install -q -c requirements/constraints.txt -e ".[all]"
# robomimic 0.3.0 and lerobot 0.4.4 for the interop tests, without their declared deps (old
# torch pins) and outside site-packages: their torchvision (the PyPI CUDA build) cannot import
# beside the CPU torch without help, so it is kept off every other process's path
# (requirements/interop-tools.txt, tests/interop_tools.py).
"$VENV/bin/python" -m pip install -q --no-deps --upgrade --target "$VENV/interop-site" -r requirements/interop-tools.txt
"$VENV/bin/python" -c "import demogen_gym, open3d, metaworld, fpsample, zarr, ompl" 2>/dev/null
touch "$stamp"
echo "[setup] ready: $VENV"
