#!/usr/bin/env bash
# Builds the ROS 2 interface packages the registry has no wheel of (tf2_msgs: TF, /tf_static)
# from their message definitions in scripts/ros2_interfaces/, with the ROS wheels' own
# generators (rosidl, ament_cmake from the registry), and installs them into the virtual
# environment beside the other message wheels. Needs cmake and a C/C++ compiler.
# Idempotent: a package that already imports is skipped.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${VENV:-.venv}
PREFIX=$(cd "$VENV" && pwd)
PY="$PREFIX/bin/python"
for pkg in scripts/ros2_interfaces/*/; do
    name=$(basename "$pkg")
    if "$PY" -c "import $name.msg" >/dev/null 2>&1; then
        continue
    fi
    for tool in cmake cc c++; do
        if ! command -v "$tool" >/dev/null 2>&1; then
            echo "setup: $tool missing, cannot build the ROS 2 interface $name (TF stays off)" >&2
            exit 0
        fi
    done
    echo "setup: building the ROS 2 interface package $name" >&2
    build=$(mktemp -d)
    trap 'rm -rf "$build"' EXIT
    # the generators are Python programs of the wheels: run them with the venv's Python
    PATH="$PREFIX/bin:$PATH" cmake -S "$pkg" -B "$build" -DCMAKE_BUILD_TYPE=Release \
        -DCMAKE_INSTALL_PREFIX="$PREFIX" -DCMAKE_PREFIX_PATH="$PREFIX" \
        -DPython3_EXECUTABLE="$PY" -DPYTHON_EXECUTABLE="$PY" -DBUILD_TESTING=OFF >"$build/log" 2>&1 \
        || { tail -30 "$build/log" >&2; exit 1; }
    PATH="$PREFIX/bin:$PATH" cmake --build "$build" --parallel 2 >>"$build/log" 2>&1 \
        || { tail -30 "$build/log" >&2; exit 1; }
    cmake --install "$build" >>"$build/log" 2>&1 || { tail -30 "$build/log" >&2; exit 1; }
    rm -rf "$build"
    trap - EXIT
    "$PY" -c "import $name.msg" || { echo "setup: $name built but does not import" >&2; exit 1; }
done
