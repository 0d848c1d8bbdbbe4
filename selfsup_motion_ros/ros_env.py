"""Make the colcon-built interface packages (ros_ws/install) visible to this process.

The generated message libraries are found through AMENT_PREFIX_PATH, PYTHONPATH and LD_LIBRARY_PATH. The dynamic
loader reads LD_LIBRARY_PATH only at process start, so when the variables are missing the console command re-executes
itself once with them set; ``scripts/env.sh`` sets the same variables for shells.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

WORKSPACE_INSTALL = Path(__file__).resolve().parents[1] / "ros_ws" / "install"
# Fast DDS transports that carry whole sweeps and camera frames through shared memory (best effort loses about a third
# of real-size sweeps with the defaults: the file says why); a profile the user set wins.
SENSOR_TRANSPORT_PROFILE = Path(__file__).resolve().parents[1] / "config" / "fastdds" / "sensor_transport.xml"
_PROFILE_VARIABLE = "FASTRTPS_DEFAULT_PROFILES_FILE"
_MARKER = "SELFSUP_MOTION_ROS_ENV"


def _prepend(environ: dict[str, str], key: str, paths: list[str]) -> None:
    current = [p for p in environ.get(key, "").split(os.pathsep) if p]
    environ[key] = os.pathsep.join([p for p in paths if p not in current] + current)


def workspace_environment(environ: dict[str, str], install: Path = WORKSPACE_INSTALL) -> dict[str, str]:
    """A copy of ``environ`` with every package under ``install`` (a colcon install base) on the three paths."""
    env = dict(environ)
    packages = sorted(p for p in install.glob("*/share") if p.is_dir()) if install.is_dir() else []
    prefixes = [str(p.parent) for p in packages]
    _prepend(env, "AMENT_PREFIX_PATH", prefixes + [sys.prefix])
    _prepend(env, "LD_LIBRARY_PATH", [f"{p}/lib" for p in prefixes])
    _prepend(env, "PYTHONPATH", [str(sp) for p in prefixes for sp in Path(p).glob("lib/python3*/site-packages")])
    env.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    if SENSOR_TRANSPORT_PROFILE.is_file():
        env.setdefault(_PROFILE_VARIABLE, str(SENSOR_TRANSPORT_PROFILE))
    return env


def use_sensor_transport_profile() -> None:
    """Give this process the sensor transport profile unless one is set: Fast DDS reads the variable when the first
    participant starts, so a node's ``main`` calls this before ``rclpy.init`` (no re-exec needed)."""
    if SENSOR_TRANSPORT_PROFILE.is_file():
        os.environ.setdefault(_PROFILE_VARIABLE, str(SENSOR_TRANSPORT_PROFILE))


def ensure_workspace_environment(argv: list[str]) -> None:
    """Re-execute the current command once with the workspace environment if the loader paths lack it."""
    use_sensor_transport_profile()
    if os.environ.get(_MARKER) or not WORKSPACE_INSTALL.is_dir():
        return
    env = workspace_environment(dict(os.environ))
    env[_MARKER] = "1"
    if env.get("LD_LIBRARY_PATH") == os.environ.get("LD_LIBRARY_PATH") and env.get("PYTHONPATH") == os.environ.get(
            "PYTHONPATH"):
        os.environ[_MARKER] = "1"
        return
    os.execve(sys.executable, [sys.executable, "-m", "selfsup_motion_ros.cli", *argv], env)
