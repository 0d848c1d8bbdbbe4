"""``selfsup-motion simulate``: write a synthetic nuScenes-like scene (selfsup_motion_ros.sim) as a ROS 2 bag.

The bag follows the topic contract: /lidar_top, six cameras (JPEG) with camera_info at every frame, /tf (ego pose at
every sensor stamp), /tf_static (extrinsics) and /ground_truth/objects at every sweep. ``--snapshot`` also writes a
PNG of the mid-scene sweep (BEV with ground-truth boxes) beside the six camera images.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

from selfsup_motion_ros.commands.options import add_preset_option
from selfsup_motion_ros.config import Config, load_config
from selfsup_motion_ros.data.bag import STORAGES
from selfsup_motion_ros.data.simulated import simulate_to_bag
from selfsup_motion_ros.sim.config import parse_resolution
from selfsup_motion_ros.sim.mix import SceneMix, mixed_scene_config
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
    parser.add_argument("--mix", action="store_true",
                        help="vary traffic and ego behaviour by seed (the training data set's scene mix)")
    parser.add_argument("--snapshot", default=None, metavar="PNG", help="also write a picture of mid-scene here")
    add_preset_option(parser)


def _config(args: argparse.Namespace) -> Config:
    config = load_config(args.config, presets=args.preset)
    if args.resolution is not None:
        sim = dataclasses.replace(config.sim, resolution=parse_resolution(args.resolution))
        config = dataclasses.replace(config, sim=sim)
    if getattr(args, "mix", False):
        config = dataclasses.replace(config, sim=mixed_scene_config(config.sim, seed=args.seed, mix=SceneMix()))
    return config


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
