#!/usr/bin/env bash
# Creates .venv with everything Ariadne needs on a fresh machine, including the system
# packages from apt (libusb-1.0-0 for Open3D, chromium for the browser tests).
# Idempotent: re-running only installs what changed.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${VENV:-.venv}
PYTHON=${PYTHON:-python3.11}
command -v "$PYTHON" >/dev/null 2>&1 || PYTHON=python3

# System packages from apt, only those missing; one `apt-get update` for all of them.
# libusb-1.0-0: Open3D links against it. chromium: the headless browser of the browser tests
# (campaign report, web viewer); Debian's package, so no tool downloads a browser of its own.
APT_PACKAGES=()
ldconfig -p 2>/dev/null | grep 'libusb-1.0.so.0' >/dev/null || APT_PACKAGES+=(libusb-1.0-0)
if ! command -v chromium >/dev/null 2>&1 && ! command -v chromium-browser >/dev/null 2>&1; then
    APT_PACKAGES+=(chromium)
fi
# cmake and a C++ compiler build the ROS 2 interfaces no wheel provides (tf2_msgs, below)
command -v cmake >/dev/null 2>&1 || APT_PACKAGES+=(cmake)
command -v c++ >/dev/null 2>&1 || APT_PACKAGES+=(g++)
if [ ${#APT_PACKAGES[@]} -gt 0 ]; then
    echo "setup: installing ${APT_PACKAGES[*]} with apt (chromium: ~1.5 min)" >&2
    SUDO=""
    [ "$(id -u)" -ne 0 ] && SUDO="sudo"
    # Another apt run (a second worktree's setup) holds the lock: wait for it, not fail.
    APT="$SUDO apt-get -o DPkg::Lock::Timeout=600 -y -qq"
    $APT update
    DEBIAN_FRONTEND=noninteractive $APT install "${APT_PACKAGES[@]}" >/dev/null
fi

if [ ! -x "$VENV/bin/python" ]; then
    "$PYTHON" -m venv "$VENV"
fi
"$VENV/bin/python" -m pip install -q --upgrade pip 2>/dev/null || true
"$VENV/bin/python" -m pip install -q -e '.[dev,ros2,ros2-build]'
# tf2_msgs (TF, /tf_static) has no wheel: built once from its definition (~1-2 min)
VENV="$VENV" scripts/build_ros2_interfaces.sh
"$VENV/bin/python" -c "import open3d, gtsam, py_trees, mission, rerun, tf2_msgs.msg" >/dev/null
touch "$VENV/.installed"
