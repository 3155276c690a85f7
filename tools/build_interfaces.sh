#!/usr/bin/env bash
# Generate and compile the ROS interface packages of ros_interfaces/ (tf2_msgs: no Kilted
# wheel) into a virtual environment: its lib/ (the ROS wheels' libraries, on the loader
# path their bootstrapper sets), share/ and site-packages. Usage: build_interfaces.sh VENV
# Needs cmake and a C/C++ compiler; the generators come from requirements-ros-build.txt.
set -euo pipefail
venv=$(cd "${1:?usage: build_interfaces.sh VENV}" && pwd)
root=$(cd "$(dirname "$0")/.." && pwd)
for tool in cmake cc c++; do
  command -v "$tool" >/dev/null || { echo "build_interfaces: $tool not found (needed to build tf2_msgs)" >&2; exit 1; }
done
for pkg in "$root"/ros_interfaces/*/; do
  name=$(basename "$pkg")
  build=$(mktemp -d)
  trap 'rm -rf "$build"' EXIT
  echo "building $name into $venv"
  (cd "$build" &&
   PATH="$venv/bin:$PATH" AMENT_PREFIX_PATH="$venv" cmake "$pkg" -DCMAKE_PREFIX_PATH="$venv" \
     -DCMAKE_INSTALL_PREFIX="$venv" -DPython3_EXECUTABLE="$venv/bin/python" \
     -DBUILD_TESTING=OFF -DCMAKE_BUILD_TYPE=Release >build.log 2>&1 &&
   PATH="$venv/bin:$PATH" AMENT_PREFIX_PATH="$venv" cmake --build . -j "$(nproc)" >>build.log 2>&1 &&
   cmake --install . >>build.log 2>&1) || {
    echo "build_interfaces: building $name failed; the end of its log:" >&2
    tail -30 "$build/build.log" >&2
    exit 1
  }
  rm -rf "$build"
  trap - EXIT
done
