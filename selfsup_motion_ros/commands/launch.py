"""``selfsup-motion launch config/online.yaml``: player + labeler + trainer + predictor as separate processes."""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("launch_file", help="launch YAML (a launch: section and one ros__parameters section per node)")
    parser.add_argument("--bag", help="override the player's bag")
    parser.add_argument("--record", metavar="OUT", help="also record the outputs into the MCAP bag OUT")


def run(args: argparse.Namespace) -> int:
    from selfsup_motion_ros.launcher import launch, read_launch_file

    overrides = {"player": {"bag": args.bag}} if args.bag else None
    codes = launch(read_launch_file(args.launch_file, overrides=overrides), record=args.record)
    print("[launch] exit codes: " + ", ".join(f"{k}={v}" for k, v in codes.items()))
    # SIGINT-terminated nodes exit 0 (clean) or -2 / 130; anything else is a failure.
    return 0 if all(c in (0, -2, 130) for c in codes.values()) else 1
