"""``selfsup-motion play BAG``: publish a bag over DDS at its recorded timing (raw CDR, no re-serialisation)."""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", help="bag directory (MCAP or sqlite3)")
    parser.add_argument("--rate", type=float, default=1.0, help="playback rate factor (default 1.0)")
    parser.add_argument("--start-offset", type=float, default=0.0, metavar="S",
                        help="skip the first S seconds of the recording (latched topics are still sent)")
    parser.add_argument("--loop", action="store_true", help="start over at the end (time jumps back)")
    parser.add_argument("--clock-hz", type=float, default=100.0, help="/clock rate; 0 disables /clock")
    parser.add_argument("--topics", nargs="+", metavar="TOPIC", help="only these topics")
    parser.add_argument("--delay", type=float, default=1.0, metavar="S",
                        help="wait up to S seconds for every topic to have a subscriber before playing (default 1)")


def run(args: argparse.Namespace) -> int:
    from selfsup_motion_ros.nodes.player import main

    ros_args = ["-p", f"bag:={args.bag}", "-p", f"rate:={float(args.rate)}",
                "-p", f"start_offset:={float(args.start_offset)}", "-p", f"loop:={str(args.loop).lower()}",
                "-p", f"clock_hz:={float(args.clock_hz)}", "-p", f"delay_s:={float(args.delay)}"]
    if args.topics:
        ros_args += ["-p", f"topics:=[{','.join(repr(t) for t in args.topics)}]"]
    stats = main(["selfsup-motion-play", "--ros-args", *ros_args])
    if stats.error is not None:
        raise ValueError(stats.error)
    return 0
