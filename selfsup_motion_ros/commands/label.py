"""``selfsup-motion label BAG --out DIR``: pseudo-label a bag offline into a replay buffer of labelled windows.

``--report`` measures the labels against the bag's ground-truth boxes (simulated bags); ``--pictures DIR`` writes
camera and BEV pictures of every n-th labelled sweep.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from selfsup_motion_ros.commands.options import add_preset_option
from selfsup_motion_ros.config import load_config
from selfsup_motion_ros.core.types import BoxSet
from selfsup_motion_ros.labels.builder import PreparedSweep, WindowBuilder
from selfsup_motion_ros.labels.offline import BagLabelling
from selfsup_motion_ros.labels.pictures import save_pictures
from selfsup_motion_ros.labels.pipeline import SweepLabeler
from selfsup_motion_ros.labels.quality import LabelQuality, point_instances
from selfsup_motion_ros.training.windows_file import WINDOWS_NAME, label_bag_to_file

SUMMARY_NAME = "label_summary.json"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", help="ROS 2 bag (directory, .mcap or .db3)")
    parser.add_argument("--out", required=True, help=f"output directory: {WINDOWS_NAME} (replay buffer) and "
                                                     f"{SUMMARY_NAME}")
    parser.add_argument("--config", help="YAML configuration (sections labels, grid, topics, replay)")
    parser.add_argument("--report", action="store_true",
                        help="measure label quality against the bag's ground-truth boxes")
    parser.add_argument("--pictures", metavar="DIR", help="write camera and BEV pictures of labelled sweeps here")
    parser.add_argument("--pictures-every", type=int, default=10, metavar="N",
                        help="picture every N-th labelled sweep (default 10)")
    parser.add_argument("--moving-speed", type=float, default=1.0,
                        help="--report: ground-truth boxes faster than this are moving [m/s] (default 1.0)")
    parser.add_argument("--max-windows", type=int, help="stop after this many windows")
    add_preset_option(parser)


class _Observer:
    """Per labelled sweep: quality counts against ground truth and pictures."""

    def __init__(self, args: argparse.Namespace, grid, *, box_margin_m: float) -> None:
        self.args = args
        self.grid = grid
        self.box_margin_m = box_margin_m
        self.quality = LabelQuality()
        self.boxes: dict[int, BoxSet] = {}
        self.labelled = 0
        self.missing_gt = 0

    def add_boxes(self, boxes: BoxSet) -> None:
        if not self.args.report:
            return
        self.boxes[boxes.stamp_ns] = boxes
        for stamp in sorted(self.boxes)[:-200]:  # bounded: a few seconds of sweeps
            del self.boxes[stamp]

    def __call__(self, sweep: PreparedSweep) -> None:
        self.labelled += 1
        labels = sweep.labels
        if self.args.report:
            boxes = self.boxes.get(sweep.stamp_ns)
            if boxes is None:
                self.missing_gt += 1
            else:
                crop = self.grid.in_crop(sweep.points)
                instance, moving, speed = point_instances(sweep.points[crop], sweep.T_map_base, boxes,
                                                          moving_speed=self.args.moving_speed,
                                                          margin=self.box_margin_m)
                self.quality.add(labels.mask[crop], labels.pieces[crop], instance, moving, speed,
                                 range_m=np.hypot(sweep.points[crop, 0], sweep.points[crop, 1]))
        if self.args.pictures and (self.labelled - 1) % max(1, self.args.pictures_every) == 0:
            save_pictures(self.args.pictures, f"sweep_{sweep.stamp_ns}", sweep.points, labels, grid=self.grid)


def run(args: argparse.Namespace) -> int:
    config = load_config(args.config, presets=args.preset)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    observer = _Observer(args, config.grid, box_margin_m=config.eval.box_margin_m)
    state = BagLabelling(None, None, (), ())  # filled by label_bag
    labelled = label_bag_to_file(args.bag, config, out, on_sweep_labelled=observer if (args.report or args.pictures)
                                 else None, on_boxes=observer.add_boxes, max_windows=args.max_windows, result=state)
    written, points, dynamic = labelled.windows, labelled.points, labelled.dynamic_points
    summary = _summary(state.builder, state.labeler, observer, written, args)
    # Judged without ground truth too: on an all-static clip any dynamic point is a false one.
    summary["dynamic_fraction"] = round(dynamic / points, 4) if points else None
    if state.missing_cameras:
        summary["missing_cameras"] = list(state.missing_cameras)
    (out / SUMMARY_NAME).write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary, indent=2))
    if not written:
        print(f"selfsup-motion label: error: no window labelled from {args.bag} (see the builder's counts above)",
              file=sys.stderr)
    return 0 if written else 1


def _summary(builder: WindowBuilder, labeler: SweepLabeler, observer: _Observer, written: int,
             args: argparse.Namespace) -> dict:
    stats = builder.stats
    labelled = max(stats.sweeps_labelled, 1)
    summary = {
        "windows": written,
        "builder": {k: v for k, v in vars(stats).items()},
        "seconds_per_labelled_sweep": {k: round(v / labelled, 4) for k, v in labeler.timer.seconds.items()},
    }
    if args.report:
        summary["quality"] = observer.quality.summary()
        summary["quality"]["sweeps_without_ground_truth"] = observer.missing_gt
    return summary
