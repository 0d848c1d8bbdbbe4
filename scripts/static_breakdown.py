"""Where a checkpoint's static error comes from: the static cells of MotionNet's protocol at 1.0 s, by distance to
the nearest moving cell and by the share of their points that is ground, each bin's share of cells, mean error,
share of the static error and how many the model did not hold at zero.

    python scripts/static_breakdown.py models/cpu-small bags/generated/heldout-1001 [BAG ...] [--every 3]
        [--set model.ground_still_share=0]
"""

from __future__ import annotations

import argparse

import numpy as np
from scipy.ndimage import distance_transform_edt

from selfsup_motion_ros.commands.options import set_overrides
from selfsup_motion_ros.data.gt_samples import gt_samples
from selfsup_motion_ros.inference import MotionPredictor
from selfsup_motion_ros.labels.ground import ground_mask
from selfsup_motion_ros.model.metrics import evaluated_cells, motion_groups

DISTANCE_BINS_M = (0.5, 1.0, 2.0, 4.0, 8.0, np.inf)
GROUND_BINS = (0.0, 0.01, 0.5, 1.0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoint")
    parser.add_argument("bags", nargs="+")
    parser.add_argument("--every", type=int, default=3, help="every N-th evaluated sweep (default 3)")
    parser.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                        help="inference-time keys laid over the checkpoint's config, as eval --set")
    args = parser.parse_args()
    predictor = MotionPredictor.from_checkpoint(args.checkpoint, overrides=set_overrides(args.set))
    config, grid = predictor.config, predictor.config.grid
    at_1s = predictor.config.model.horizons_s.index(1.0)
    error, distance, ground_share, held = [], [], [], []
    for bag in args.bags:
        for i, sample in enumerate(gt_samples(bag, config, progress=False)):
            if i % args.every:
                continue
            pred = predictor.predict(sample.frames, stamp_ns=sample.stamp_ns, frame_id="base_link").displacement
            groups = motion_groups(np.moveaxis(sample.displacement, -1, 1), sample.horizons_s)
            static = groups["static"] & evaluated_cells(sample.non_empty, sample.valid)
            moving = (groups["slow"] | groups["fast"]) & sample.valid
            gt = sample.displacement[list(sample.horizons_s).index(1.0)]
            current = sample.frames[-1]
            cell = grid.linear_cell_of(current)
            inside = cell >= 0
            count = np.bincount(cell[inside], minlength=grid.height * grid.width)
            ground = np.bincount(cell[inside], weights=ground_mask(current, config=config.labels.ground)[inside],
                                 minlength=grid.height * grid.width)
            share = (ground / np.maximum(count, 1)).reshape(grid.shape)
            error.append(np.linalg.norm(pred[at_1s] - gt, axis=-1)[static])
            distance.append((distance_transform_edt(~moving) * grid.cell_size)[static])
            ground_share.append(share[static])
            held.append((np.abs(pred[at_1s]).sum(axis=-1) == 0)[static])
    error, distance = np.concatenate(error), np.concatenate(distance)
    ground_share, held = np.concatenate(ground_share), np.concatenate(held)
    total = error.sum()
    print(f"{len(error)} static cells, mean error {error.mean():.4f} m, held at zero {held.mean():.3f}")

    def row(name: str, cells: np.ndarray) -> None:
        if cells.any():
            print(f"{name:<34} cells {cells.mean():6.3f}  mean error {error[cells].mean():6.3f} m  "
                  f"share of the static error {error[cells].sum() / total:6.3f}  not held {1 - held[cells].mean():.3f}")

    low = 0.0
    for high in DISTANCE_BINS_M:
        row(f"nearest moving cell ({low:.1f}, {high:.1f}] m", (distance > low) & (distance <= high))
        low = high
    for low, high in zip(GROUND_BINS[:-1], GROUND_BINS[1:]):
        last = high == GROUND_BINS[-1]
        row(f"ground share [{low:.2f}, {high:.2f}{']' if last else ')'}",
            (ground_share >= low) & ((ground_share <= high) if last else (ground_share < high)))


if __name__ == "__main__":
    main()
