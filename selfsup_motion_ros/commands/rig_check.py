"""``selfsup-motion rig-check BAG``: what the bag's rig is (frames, sensors, rates, sizes, mounts, clock offsets
between streams) and what the configuration will do with it. Exits 1 when something would stop the offline tools
or the nodes (a topic or frame they need is missing)."""

from __future__ import annotations

import argparse
import json

from selfsup_motion_ros.commands.options import add_preset_option


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", help="bag directory (rosbag2, MCAP or sqlite3), or a single .mcap / .db3 file")
    parser.add_argument("--config", help="YAML config the bag is to be used with (defaults otherwise)")
    parser.add_argument("--seconds", type=float, default=10.0, help="read the first this many seconds (default 10)")
    parser.add_argument("--json", action="store_true", help="print the report as JSON")
    add_preset_option(parser)


def run(args: argparse.Namespace) -> int:
    import dataclasses

    from selfsup_motion_ros.config import load_config
    from selfsup_motion_ros.data.rig import format_rig_report, inspect_rig

    if not args.seconds > 0:
        raise ValueError(f"--seconds must be > 0, got {args.seconds}")
    report = inspect_rig(args.bag, load_config(args.config, presets=args.preset), seconds=args.seconds)
    print(json.dumps(dataclasses.asdict(report), indent=2) if args.json else format_rig_report(report))
    return 1 if report.problems else 0
