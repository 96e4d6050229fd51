#!/usr/bin/env bash
# One-command setup of roadsense: .venv with pinned deps, perception_msgs built with
# real rosidl into the venv, perception_nodes installed (editable). Idempotent: a
# re-run with nothing changed only checks stamps and finishes in seconds.
set -euo pipefail
cd "$(dirname "$0")"
root=$(pwd)
venv="$root/.venv"
py=${PYTHON:-python3.11}
command -v "$py" >/dev/null || py=python3

say() { printf '[setup] %s\n' "$*"; }
stamp_of() { cat "$@" | sha256sum | cut -d' ' -f1; }

if [ ! -x "$venv/bin/python" ]; then
  say "creating $venv"
  "$py" -m venv "$venv"
fi
export PIP_DISABLE_PIP_VERSION_CHECK=1

pins_stamp=$(stamp_of requirements/pins.txt)
if [ "$(cat "$venv/.pins_stamp" 2>/dev/null)" != "$pins_stamp" ]; then
  say "installing pinned dependencies (requirements/pins.txt)"
  "$venv/bin/pip" install -q -r requirements/pins.txt 2>&1 | grep -v "is ignored: it is neither a file nor a directory" || true
  "$venv/bin/python" -c "import torch, cv2, rclpy, rosbags, mcap" \
    || { echo "[setup] dependency install failed (see pip output above)" >&2; exit 1; }
  echo "$pins_stamp" > "$venv/.pins_stamp"
else
  say "dependencies up to date"
fi

msgs_stamp=$(stamp_of msg_schemas/package.xml msg_schemas/CMakeLists.txt msg_schemas/msg/*.msg "$venv/.pins_stamp")
if [ "$(cat "$venv/.msgs_stamp" 2>/dev/null)" != "$msgs_stamp" ]; then
  say "building perception_msgs with rosidl"
  build="$root/build/msg_schemas"
  rm -rf "$build" && mkdir -p "$build"
  (
    cd "$build"
    export CMAKE_PREFIX_PATH="$venv" AMENT_PREFIX_PATH="$venv" PATH="$venv/bin:$PATH"
    cmake "$root/msg_schemas" -DCMAKE_INSTALL_PREFIX="$venv" \
      -DPython3_EXECUTABLE="$venv/bin/python" -DBUILD_TESTING=OFF > cmake.log 2>&1 \
      || { tail -40 cmake.log >&2; exit 1; }
    make -j2 > make.log 2>&1 || { tail -40 make.log >&2; exit 1; }
    make install > install.log 2>&1 || { tail -40 install.log >&2; exit 1; }
  )
  "$venv/bin/python" -c "from perception_msgs.msg import Scene, DepthSegmentation" \
    || { echo "[setup] perception_msgs built but does not import" >&2; exit 1; }
  echo "$msgs_stamp" > "$venv/.msgs_stamp"
else
  say "perception_msgs up to date"
fi

pkg_stamp=$(stamp_of setup.py package.xml "$venv/.pins_stamp")
if [ "$(cat "$venv/.pkg_stamp" 2>/dev/null)" != "$pkg_stamp" ]; then
  say "installing perception_nodes (editable)"
  "$venv/bin/pip" install -q --no-deps --no-build-isolation -e . 2>&1 | grep -v "is ignored: it is neither" || true
  echo "$pkg_stamp" > "$venv/.pkg_stamp"
else
  say "perception_nodes up to date"
fi
say "done. Activate with: source .venv/bin/activate"
