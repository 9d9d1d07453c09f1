#!/usr/bin/env bash
# Creates .venv with everything Ariadne needs on a fresh machine, including the one system
# library Open3D links against (libusb-1.0-0). Idempotent: re-running only installs what changed.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${VENV:-.venv}
PYTHON=${PYTHON:-python3.11}
command -v "$PYTHON" >/dev/null 2>&1 || PYTHON=python3

if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
    echo "setup: installing libusb-1.0-0 (needed by Open3D) with apt" >&2
    SUDO=""
    [ "$(id -u)" -ne 0 ] && SUDO="sudo"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq libusb-1.0-0 >/dev/null
fi

if [ ! -x "$VENV/bin/python" ]; then
    "$PYTHON" -m venv "$VENV"
fi
"$VENV/bin/python" -m pip install -q --upgrade pip 2>/dev/null || true
"$VENV/bin/python" -m pip install -q -e '.[dev,ros2]'
"$VENV/bin/python" -c "import open3d, gtsam, py_trees, mission" >/dev/null
touch "$VENV/.installed"
