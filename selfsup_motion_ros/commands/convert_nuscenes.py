"""``selfsup-motion convert-nuscenes``: nuScenes scenes -> ROS 2 bags (one per scene), see ``data.nuscenes``."""

from __future__ import annotations

import argparse
import sys

from selfsup_motion_ros.config import load_config
from selfsup_motion_ros.data.bag import STORAGES
from selfsup_motion_ros.data.nuscenes import convert_nuscenes


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--dataroot", required=True, help="nuScenes root holding samples/, sweeps/ and <version>/")
    parser.add_argument("--version", default="v1.0-mini", help="table version directory (default %(default)s)")
    parser.add_argument("--scene", action="append", default=[], metavar="NAME",
                        help="scene to convert, e.g. scene-0061 (repeatable; default: every scene)")
    parser.add_argument("--out", required=True, help="output directory: one bag directory per scene")
    parser.add_argument("--storage", choices=sorted(STORAGES), default="mcap", help="bag storage (default mcap)")
    parser.add_argument("--strict", action="store_true",
                        help="stop at the first missing or corrupt data file instead of skipping and counting it")
    parser.add_argument("--config", default=None, help="YAML config whose 'topics' section names the topics and the "
                                                        "cameras (a camera channel is converted when a configured "
                                                        "camera has its lower-cased name)")
    parser.add_argument("--lidar-channel", default="LIDAR_TOP",
                        help="the LiDAR's channel in the sensor table (nuScenes-format data of another rig)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    try:
        topics = load_config(args.config).topics
        reports = convert_nuscenes(args.dataroot, args.version, args.out, scenes=args.scene, storage=args.storage,
                                   strict=args.strict, topics=topics, lidar_channel=args.lidar_channel,
                                   progress=not args.no_progress)
    except (FileNotFoundError, ValueError) as err:
        print(f"convert-nuscenes: {err}", file=sys.stderr)
        return 1
    for report in reports:
        print(report.summary())
    skipped = sum(len(r.skipped) for r in reports)
    print(f"converted {len(reports)} scene(s) to {args.out}; skipped {skipped} file(s)"
          + (" (listed above and in each <scene>.conversion.json)" if skipped else ""))
    return 0
