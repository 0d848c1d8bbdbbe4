"""``selfsup-motion launch launch/online.launch.yaml``: the nodes of a ROS 2 YAML launch file, one process each."""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("launch_file", help="a launch file in ROS 2's YAML launch format (launch/online.launch.yaml)")
    parser.add_argument("--arg", action="append", default=[], metavar="NAME:=VALUE",
                        help="a launch argument, as `ros2 launch FILE NAME:=VALUE` (repeatable)")
    parser.add_argument("--bag", help="the bag to replay (the launch argument bag)")
    parser.add_argument("--record", metavar="OUT", help="also record the outputs into the MCAP bag OUT (the launch "
                                                        "arguments record and record_out)")


def launch_arguments(args: argparse.Namespace) -> dict[str, str]:
    """``--arg NAME:=VALUE``, ``--bag`` and ``--record`` as launch arguments."""
    out = {}
    for item in args.arg:
        name, sep, value = item.partition(":=")
        if not sep or not name:
            raise ValueError(f"--arg takes NAME:=VALUE, got {item!r}")
        out[name] = value
    if args.bag:
        out["bag"] = args.bag
    if args.record:
        out.update(record="true", record_out=args.record)
    return out


def run(args: argparse.Namespace) -> int:
    from selfsup_motion_ros.launch_description import read_launch_file
    from selfsup_motion_ros.launcher import launch

    codes = launch(read_launch_file(args.launch_file, arguments=launch_arguments(args)))
    print("[launch] exit codes: " + ", ".join(f"{k}={v}" for k, v in codes.items()))
    # SIGINT-terminated nodes exit 0 (clean) or -2 / 130; anything else is a failure.
    return 0 if all(c in (0, -2, 130) for c in codes.values()) else 1
