"""``selfsup-motion monitor``: print the running nodes' diagnostics live (rates, windows, losses, latency)."""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--period", type=float, default=1.0, help="refresh period [s]")
    parser.add_argument("--no-clear", action="store_true", help="append instead of redrawing the screen")
    parser.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds (0 = Ctrl-C)")


def run(args: argparse.Namespace) -> int:
    from selfsup_motion_ros.nodes.monitor import main

    main(period_s=args.period, clear=not args.no_clear, duration_s=args.duration)
    return 0
