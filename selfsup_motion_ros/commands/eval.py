"""``selfsup-motion eval --checkpoint CKPT BAG...``: MotionNet's evaluation protocol on bags with ground truth.

Writes OUT/metrics.json and OUT/metrics.md (static / slow / fast mean and median L2 error at 1.0 s and 0.5 s), and
pictures: predicted vs ground-truth BEV flow for a few frames and the error by ground-truth speed.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from selfsup_motion_ros.commands.options import add_preset_option, set_overrides


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bags", nargs="+", metavar="BAG", help="bags with ground truth (held-out scenes)")
    parser.add_argument("--checkpoint", action="append", required=True, metavar="CKPT",
                        help="a checkpoint file or run checkpoint directory (newest is used); repeat the option "
                             "to compare several")
    parser.add_argument("--name", nargs="+", metavar="NAME", help="a name per checkpoint for the tables")
    parser.add_argument("--out", required=True, help="output directory")
    parser.add_argument("--config", help="YAML for the eval: and topics: sections, the bag's topic names (grid and "
                                         "model come from each checkpoint)")
    parser.add_argument("--pictures", type=int, default=3, metavar="N", help="flow pictures of N frames (0 = none)")
    parser.add_argument("--precision", choices=("fp32", "bf16", "int8"), default="fp32",
                        help="inference precision (int8: with --runtime onnxruntime and --calibration)")
    parser.add_argument("--calibration", metavar="BAG", help="int8: calibrate on the first sweeps of this bag (inputs "
                                                             "only; a scene other than the evaluated ones)")
    parser.add_argument("--runtime", choices=("torch", "onnxruntime"), default="torch",
                        help="run the network in torch or, exported to ONNX, in ONNX Runtime")
    parser.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                        help="lay a value over each checkpoint's config, for keys that act at inference, e.g. --set "
                             "model.state_threshold=0.7 (YAML value; repeatable)")
    add_preset_option(parser)


def run(args: argparse.Namespace) -> int:
    from selfsup_motion_ros.config import load_config
    from selfsup_motion_ros.evaluation.protocol import evaluate_bags
    from selfsup_motion_ros.inference import InferenceSettings

    names = args.name or [Path(c).parent.name if Path(c).is_file() else Path(c).name for c in args.checkpoint]
    if len(names) != len(args.checkpoint):
        raise ValueError(f"{len(names)} names for {len(args.checkpoint)} checkpoints")
    table = evaluate_bags(dict(zip(names, args.checkpoint)), args.bags, out=Path(args.out),
                          bag_config=load_config(args.config, presets=args.preset),
                          bag_topics=bool(args.config or args.preset), pictures=args.pictures,
                          settings=InferenceSettings(precision=args.precision, runtime=args.runtime),
                          calibration_bag=args.calibration,
                          model_overrides=set_overrides(args.set))
    print(table)
    return 0
