"""``selfsup-motion``: one console command, a subcommand per job.

Each subcommand lives in ``selfsup_motion_ros/commands/<name>.py`` and exposes ``add_arguments(parser)`` and
``run(args) -> int``; modules are imported only when their subcommand runs, so ``--help`` stays fast and a subcommand's
heavy dependencies (torch, rclpy) load only when needed.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from selfsup_motion_ros import __version__
from selfsup_motion_ros.core.allocator import reuse_freed_memory
from selfsup_motion_ros.ros_env import ensure_workspace_environment

# name -> (module under selfsup_motion_ros.commands, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "bag-info": ("bag_info", "summarise a bag: topics, types, counts, rates and time span"),
    "rig-check": ("rig_check", "what a bag's rig is (frames, sensors, rates, sizes, mounts, clock offsets) and what "
                               "the config will do with it"),
    "label": ("label", "label a bag offline: static/dynamic masks and rigid pieces per window (--report, --pictures)"),
    "convert-nuscenes": ("convert_nuscenes", "convert nuScenes scenes (JSON tables + files) to ROS 2 bags"),
    "play": ("play", "publish a bag over DDS at its recorded timing, with /clock"),
    "dataset": ("dataset", "prepare a training data set of synthetic scenes: simulate, label, oracle, ground truth"),
    "train": ("train", "train MotionNet on bags: self-supervised (the paper), supervised or zero-flow baseline"),
    "probe-loss": ("probe_loss", "fit a free flow field to the self-supervised loss: does its optimum point at the "
                                 "true motion?"),
    "results": ("results", "train and evaluate the paper's ablation variants into a results page"),
    "launch": ("launch", "start the online system (player, labeler, trainer, predictor) from a launch YAML"),
    "monitor": ("monitor", "print the nodes' diagnostics live"),
    "demo": ("demo", "the main job: learn online from a synthetic held-out bag and report (README's first command)"),
    "eval": ("eval", "evaluate checkpoints on bags with ground truth (MotionNet's protocol), with pictures"),
    "export": ("export", "export a checkpoint's network to ONNX (with its metadata) for runtimes outside this package"),
    "simulate": ("simulate", "generate a synthetic nuScenes-like scene (LiDAR, six cameras, poses, GT) as a bag"),
}


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser: lists the subcommands; each subcommand's own arguments load with its module."""
    parser = argparse.ArgumentParser(
        prog="selfsup-motion",
        description="Self-supervised BEV motion prediction from LiDAR and cameras (ROS 2 Jazzy).",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    parser.add_argument("--debug", action="store_true", help="show the traceback of an error (default: one line)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (_, help_text) in COMMANDS.items():
        sub.add_parser(name, help=help_text, add_help=False)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    debug = bool(argv) and argv[0] == "--debug"
    argv = argv[1:] if debug else argv
    if not argv or argv[0] not in COMMANDS:
        build_parser().parse_args(argv)  # prints help, the version or a usage error, and exits
        return 2
    name, rest = argv[0], argv[1:]
    ensure_workspace_environment(argv)
    reuse_freed_memory()  # predictions and whole-grid training steps reuse their tensors' memory (core/allocator.py)
    module_name, help_text = COMMANDS[name]
    module = importlib.import_module(f"selfsup_motion_ros.commands.{module_name}")
    parser = argparse.ArgumentParser(prog=f"selfsup-motion {name}", description=help_text)
    module.add_arguments(parser)
    args = parser.parse_args(rest)
    try:
        return int(module.run(args) or 0)
    except (ValueError, FileNotFoundError) as err:
        if debug:
            raise
        # Bad input (a missing bag, a malformed file, a wrong option value) is reported, not dumped as a traceback.
        print(f"selfsup-motion {name}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
