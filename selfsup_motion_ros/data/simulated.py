"""Simulated scenes written as bags of the topic contract: the simulator's event stream (``sim.scene``) through the
bag writer. ``simulate_to_bag`` is the service behind ``selfsup-motion simulate``, the data set builder, tests and
benchmarks."""

from __future__ import annotations

import json
from pathlib import Path

from tqdm import tqdm

from selfsup_motion_ros.config import Config
from selfsup_motion_ros.core.types import BoxSet, CameraCalibration, CameraFrame, Sweep
from selfsup_motion_ros.data.bag import BagWriter
from selfsup_motion_ros.sim.scene import EgoPose, SceneEvent, StaticTransforms, scene_size, simulate_scene


def write_event(writer: BagWriter, event: SceneEvent) -> None:
    """Write one SceneEvent with the bag writer's method for its kind."""
    data = event.data
    if isinstance(data, Sweep):
        writer.write_sweep(data)
    elif isinstance(data, CameraFrame):
        writer.write_camera_frame(data)
    elif isinstance(data, CameraCalibration):
        writer.write_camera_info(stamp_ns=event.stamp_ns, calibration=data)
    elif isinstance(data, EgoPose):
        writer.write_ego_pose(stamp_ns=data.stamp_ns, T_map_base=data.T_map_base)
    elif isinstance(data, BoxSet):
        writer.write_boxes(data)
    elif isinstance(data, StaticTransforms):
        writer.write_static_transforms(data.extrinsics, stamp_ns=data.stamp_ns)
    else:
        raise ValueError(f"simulate: no bag topic for scene event data of type {type(data).__name__}")


def simulate_to_bag(config: Config, *, seed: int, duration_s: float, out: str | Path, storage: str = "mcap",
                    workers: int = 1, progress: bool = True) -> dict[str, int]:
    """Generate scene ``seed`` and write it to a new bag at ``out``; returns message counts per topic."""
    total = scene_size(config.sim, duration_s)
    with BagWriter(out, topics=config.topics, storage=storage, jpeg_quality=config.sim.jpeg_quality) as writer:
        writer.set_custom_data("selfsup_motion.simulator", json.dumps(
            {"seed": seed, "duration_s": duration_s, "resolution": list(config.sim.resolution)}))
        with tqdm(total=total, desc=f"simulate seed {seed}", unit="frame", disable=not progress) as bar:
            for event in simulate_scene(config.sim, seed=seed, duration_s=duration_s, workers=workers):
                write_event(writer, event)
                if isinstance(event.data, (Sweep, CameraFrame)):
                    bar.update(1)
        return dict(writer.counts)
