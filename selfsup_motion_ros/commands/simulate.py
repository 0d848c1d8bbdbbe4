"""``selfsup-motion simulate``: write a synthetic nuScenes-like scene (selfsup_motion_ros.sim) as a ROS 2 bag.

The bag follows the topic contract: /lidar_top, six cameras (JPEG) with camera_info at every frame, /tf (ego pose at
every sensor stamp), /tf_static (extrinsics) and /ground_truth/objects at every sweep. ``--snapshot`` also writes a
PNG of the mid-scene sweep (BEV with ground-truth boxes) beside the six camera images.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

from tqdm import tqdm

from selfsup_motion_ros.core.config import Config, load_config
from selfsup_motion_ros.core.types import BoxSet, CameraCalibration, CameraFrame, Sweep
from selfsup_motion_ros.data.bag import STORAGES, BagWriter
from selfsup_motion_ros.sim.config import parse_resolution
from selfsup_motion_ros.sim.scene import EgoPose, SceneEvent, StaticTransforms, scene_size, simulate_scene
from selfsup_motion_ros.sim.snapshot import scene_snapshot, write_png


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seed", type=int, required=True, help="scene seed (non-negative integer)")
    parser.add_argument("--duration", type=float, required=True, help="scene length in seconds")
    parser.add_argument("--out", required=True, help="bag directory to create (must not exist)")
    parser.add_argument("--storage", choices=sorted(STORAGES), default="mcap", help="bag storage (default mcap)")
    parser.add_argument("--resolution", default=None,
                        help="camera WIDTHxHEIGHT, e.g. 800x450 (default from config) or 1600x900")
    parser.add_argument("--config", default=None, help="YAML config (e.g. config/sim.yaml); defaults otherwise")
    parser.add_argument("--workers", type=int, default=1, help="processes rendering and ray casting (default 1)")
    parser.add_argument("--snapshot", default=None, metavar="PNG", help="also write a picture of mid-scene here")


def _config(args: argparse.Namespace) -> Config:
    config = load_config(args.config)
    if args.resolution is not None:
        sim = dataclasses.replace(config.sim, resolution=parse_resolution(args.resolution))
        config = dataclasses.replace(config, sim=sim)
    return config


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


def run(args: argparse.Namespace) -> int:
    try:
        config = _config(args)
        counts = simulate_to_bag(config, seed=args.seed, duration_s=args.duration, out=args.out,
                                 storage=args.storage, workers=args.workers)
        if args.snapshot:
            path = write_png(args.snapshot, scene_snapshot(config.sim, seed=args.seed, duration_s=args.duration))
            print(f"snapshot: {path}")
    except (ValueError, FileNotFoundError) as err:
        print(f"simulate: {err}", file=sys.stderr)
        return 2
    print(f"bag: {args.out} ({args.storage})")
    for topic, count in sorted(counts.items()):
        print(f"  {topic}: {count}")
    return 0
