"""A synthetic scene for the benchmarks whose own process imports neither torch nor rclpy: a fresh interpreter
simulates it (``python bench/child_scene.py OUT``)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path


def simulated_in_child(directory: str | Path) -> str:
    """Simulate ``scenes.SCENE_S`` of seed 11 into ``directory``/scene-11 in a fresh interpreter; its path."""
    out = Path(directory) / "scene-11"
    subprocess.run([sys.executable, __file__, str(out)], check=True)
    return str(out)


if __name__ == "__main__":
    from selfsup_motion_ros.config import load_config
    from selfsup_motion_ros.data.simulated import simulate_to_bag

    from scenes import SCENE_S

    simulate_to_bag(load_config(), seed=11, duration_s=SCENE_S, out=Path(sys.argv[1]), progress=False)
