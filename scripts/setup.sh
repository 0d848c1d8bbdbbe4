#!/usr/bin/env bash
# Set up the project from nothing, idempotently: a venv with the pinned packages (requirements.lock), the package
# installed editable, and the colcon workspace (interface messages) built. Quick when nothing changed: each step
# keeps a stamp of what it was made from and is skipped while that is unchanged.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
venv="$root/.venv"
python_bin="${PYTHON:-python3}"

log() { printf '[setup] %s\n' "$*"; }
hash_of() { cat "$@" | sha256sum | cut -d' ' -f1; }

# The ROS 2 Jazzy wheels are built for CPython 3.11 only.
py_version="$("$python_bin" -c 'import sys; print("%d.%d" % sys.version_info[:2])')"
if [ "$py_version" != "3.11" ]; then
  echo "[setup] error: ROS 2 Jazzy wheels need CPython 3.11, but $python_bin is $py_version (set PYTHON=...)" >&2
  exit 1
fi

if [ ! -x "$venv/bin/python" ]; then
  log "creating venv at $venv"
  "$python_bin" -m venv "$venv"
fi
# shellcheck disable=SC1091
. "$venv/bin/activate"

req_stamp="$venv/.ssm-requirements"
req_hash="$(hash_of requirements.lock pyproject.toml)"
if [ "$(cat "$req_stamp" 2>/dev/null)" != "$req_hash" ]; then
  log "installing pinned packages (first run: a few minutes; torch is large)"
  python -m pip install --quiet --upgrade "pip==26.3"
  python -m pip install --quiet -r requirements.lock
  python -m pip install --quiet --no-deps --no-build-isolation -e .
  echo "$req_hash" > "$req_stamp"
else
  log "python packages up to date"
fi

# The std_msgs wheel's exported CMake targets name build-time include paths of the wheel builder; point them at ours.
py_include="$(python -c 'import sysconfig; print(sysconfig.get_paths()["include"])')"
np_include="$(python -c 'import numpy; print(numpy.get_include())')"
mkdir -p /opt/python/cp311-cp311/include /opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core
ln -sfn "$py_include" /opt/python/cp311-cp311/include/python3.11
ln -sfn "$np_include" /opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include

# Build tf2_msgs (TFMessage only) just where the environment has no tf2_msgs of its own.
skip=()
if python - <<'PY' 2>/dev/null
import importlib.util, os, sys
spec = importlib.util.find_spec("tf2_msgs")
sys.exit(0 if spec and "ros_ws" not in (spec.origin or "") else 1)
PY
then
  log "environment provides tf2_msgs; not building the workspace copy"
  skip=(--packages-skip tf2_msgs)
fi

ws_stamp="$root/ros_ws/install/.ssm-build"
ws_hash="$(find ros_ws/src -type f -print0 | sort -z | xargs -0 sha256sum | sha256sum | cut -d' ' -f1)-${skip[*]:-all}-$req_hash"
if [ "$(cat "$ws_stamp" 2>/dev/null)" != "$ws_hash" ]; then
  log "building ros_ws with colcon"
  (
    cd ros_ws
    # A build left by another layout (copied trees instead of symlinks) makes colcon fail: always start clean.
    rm -rf build install
    export AMENT_PREFIX_PATH="$venv"
    colcon --log-base log build --symlink-install --base-paths src --build-base build --install-base install \
      --event-handlers console_cohesion- summary+ "${skip[@]}" \
      --cmake-args -DBUILD_TESTING=OFF -DPython3_EXECUTABLE="$venv/bin/python"
  )
  echo "$ws_hash" > "$ws_stamp"
else
  log "ros_ws up to date"
fi
log "done: source scripts/env.sh to use the environment"
