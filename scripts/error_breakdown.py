"""Where a checkpoint's error comes from: the cells of one motion group (fast by default, slow or static) of
MotionNet's protocol at 1.0 s by distance from the ego (or, with ``--from movers``, from the nearest moving cell),
each band's share of the cells, mean error, share of the group's error and the share the model predicts at (nearly)
zero (static cells: predicted moving, over 1 m in 1 s);
with ``--data``, how much of the same bands the cluster registration labels in a prepared data set (the
self-supervised signal for fast motion) and how far those labels are from the ground truth.

    python scripts/error_breakdown.py models/cpu-small bags/generated/heldout-1001 [BAG ...] [--every 3]
        [--group static] [--from movers] [--preset rig-c] [--data runs/dataset --scenes 6]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from scipy.ndimage import distance_transform_edt

from selfsup_motion_ros.commands.options import set_overrides
from selfsup_motion_ros.config import load_config
from selfsup_motion_ros.core.config import to_dict
from selfsup_motion_ros.data.gt_samples import gt_samples
from selfsup_motion_ros.inference import MotionPredictor
from selfsup_motion_ros.labels.mask import IGNORE
from selfsup_motion_ros.labels.quality import RANGE_BANDS_M, band_names, range_band_names
from selfsup_motion_ros.model.metrics import FAST_MAX_M, SLOW_MAX_M, motion_groups
from selfsup_motion_ros.training.batches import collate_settings, register_window
from selfsup_motion_ros.training.samples import SampleShard

NEAR_ZERO_M = 1.0  # a moving cell predicted to move less than this in 1 s is "held at zero"; a static one more: moving
MOVER_BANDS_M = (2.0, 4.0, 8.0)  # --from movers: bands of distance to the nearest moving cell
MOVING_M = 0.1  # a cell whose ground truth moves more than this in 1 s is a mover (the paper's code's static bound)


def _cell_bands(grid) -> np.ndarray:
    """(H, W) band of ``RANGE_BANDS_M`` (the label report's) of each cell's centre from the ego (base_link origin)."""
    return np.digitize(np.hypot(*grid.cell_centres()), RANGE_BANDS_M)


def mover_bands(moving: np.ndarray, cell_size: float) -> np.ndarray:
    """(H, W) band of ``MOVER_BANDS_M`` of each cell's distance [m] (centre to centre) to the nearest ``moving`` cell;
    a grid without one is all in the last band."""
    if not moving.any():
        return np.full(moving.shape, len(MOVER_BANDS_M))
    return np.digitize(distance_transform_edt(~moving, sampling=cell_size), MOVER_BANDS_M)


def model_breakdown(predictor: MotionPredictor, bags: list[str], every: int, *, group: str = "fast",
                    presets: list[str] | None = None, bands_from: str = "ego") -> None:
    """Print the ``group`` cells' error by distance band, from the ego or (``bands_from="movers"``) from the nearest
    moving cell; ``presets`` give the bags' topics (another rig's)."""
    config = predictor.config
    if presets:
        config = load_config(overrides={**to_dict(config), "topics": to_dict(load_config(presets=presets).topics)})
    grid = config.grid
    at_1s = config.model.horizons_s.index(1.0)
    band_of_cell = _cell_bands(grid)
    error, band, still = [], [], []
    for bag in bags:
        for i, sample in enumerate(gt_samples(bag, config, progress=False)):
            if i % every:
                continue
            pred = predictor.predict(sample.frames, stamp_ns=sample.stamp_ns, frame_id="base_link").displacement
            cells = motion_groups(np.moveaxis(sample.displacement, -1, 1), sample.horizons_s)[group] & sample.valid
            cells &= sample.non_empty
            gt = sample.displacement[list(sample.horizons_s).index(1.0)]
            bands = band_of_cell if bands_from == "ego" else mover_bands(
                sample.valid & (np.linalg.norm(gt, axis=-1) > MOVING_M), grid.cell_size)
            error.append(np.linalg.norm(pred[at_1s] - gt, axis=-1)[cells])
            band.append(bands[cells])
            still.append((np.linalg.norm(pred[at_1s], axis=-1) < NEAR_ZERO_M)[cells])
    error, band, still = np.concatenate(error), np.concatenate(band), np.concatenate(still)
    if group == "static":
        flag, flag_name = ~still, f"predicted over {NEAR_ZERO_M:g} m"
    else:
        flag, flag_name = still, f"predicted under {NEAR_ZERO_M:g} m"
    print(f"{group} cells at 1.0 s ({len(error)} cells, every {every}. sweep): mean error {error.mean():.3f} m; "
          f"{flag.mean():.1%} {flag_name}, {error[flag].sum() / error.sum():.1%} of the error")
    names = range_band_names() if bands_from == "ego" else band_names(MOVER_BANDS_M, "m from a mover")
    print(f"| distance | share of cells | mean error [m] | share of the error | {flag_name} |")
    print("|---|---|---|---|---|")
    for b, name in enumerate(names):
        m = band == b
        if m.any():
            print(f"| {name} | {m.mean():.1%} | {error[m].mean():.2f} | {error[m].sum() / error.sum():.1%} | "
                  f"{flag[m].mean():.1%} |")


def registration_breakdown(config, data: Path, scenes: int, every: int) -> None:
    """Registration labels of the fast cells (model grid, ground truth at 1.0 s) of the first ``scenes`` shards."""
    grid, settings = config.grid, collate_settings(config)
    band_of_cell = _cell_bands(grid).ravel()
    labelled, error, band, false_moving, static_band = [], [], [], [], []
    still_m = config.loss.registration.still_mps * settings["frame_interval_s"]
    for path in sorted((data / "shards").glob("*.npz"))[:scenes]:
        shard = SampleShard(path)
        for i in range(0, len(shard), every):
            sample = shard[i]
            window = sample.labelled(config.train.labels)
            points = window.frame_points[0][window.frame_masks[0] != IGNORE]
            steps = register_window(window, frames=settings["frames"], frame_interval_s=settings["frame_interval_s"],
                                    config=settings["registration"])
            displacement, valid, _ = sample.gt_grids(grid, (1.0,))
            gt = displacement[0].reshape(-1, 2)
            speed = np.linalg.norm(gt, axis=1)
            fast = valid.ravel() & (speed >= SLOW_MAX_M) & (speed < FAST_MAX_M)
            cell = grid.linear_cell_of(points)
            found = (cell >= 0) & np.isfinite(steps[:, 0])
            # Each cell's label: the mean over its registered points of 1 s (two steps) of motion.
            count = np.bincount(cell[found], minlength=grid.height * grid.width)
            label = np.stack([np.bincount(cell[found], weights=steps[found, k], minlength=len(count)) for k in (0, 1)],
                             axis=1) * 2.0 / np.maximum(count, 1)[:, None]
            labelled.append((count > 0)[fast])
            error.append(np.linalg.norm(label - gt, axis=1)[fast])
            band.append(band_of_cell[fast])
            # Static cells (ground truth under 0.1 m in 1 s) that a registration calls moving: false motion taught.
            static = valid.ravel() & (speed < 0.1) & (count > 0)
            false_moving.append(np.linalg.norm(label, axis=1)[static] / 2.0 > still_m)
            static_band.append(band_of_cell[static])
        shard.close()
    labelled, error, band = np.concatenate(labelled), np.concatenate(error), np.concatenate(band)
    false_moving, static_band = np.concatenate(false_moving), np.concatenate(static_band)
    print(f"\nregistration labels of the fast cells in {data} (first {scenes} scenes, every {every}. window)")
    print("| distance | fast cells | registered | label error at 1 s [m] | labels off by > 2 m | static cells "
          "registered moving |")
    print("|---|---|---|---|---|---|")
    for b, name in enumerate(range_band_names()):
        m, s = band == b, static_band == b
        r = m & labelled
        if m.any():
            print(f"| {name} | {m.sum()} | {labelled[m].mean():.1%} | "
                  f"{error[r].mean() if r.any() else float('nan'):.2f} | "
                  f"{(error[r] > 2.0).mean() if r.any() else float('nan'):.1%} | "
                  f"{false_moving[s].sum()} of {s.sum()} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoint")
    parser.add_argument("bags", nargs="*")
    parser.add_argument("--every", type=int, default=3, help="every N-th sweep or window (default 3)")
    parser.add_argument("--group", choices=("fast", "slow", "static"), default="fast",
                        help="the bags' cells of this motion group (default fast; --data counts fast cells)")
    parser.add_argument("--from", dest="bands_from", choices=("ego", "movers"), default="ego",
                        help="bands of distance from the ego (default) or from the nearest moving cell")
    parser.add_argument("--preset", action="append", default=[], metavar="NAME",
                        help="the bags' rig (its topics), as eval --preset; repeatable")
    parser.add_argument("--data", type=Path, help="a prepared data set (selfsup-motion dataset) for the labels")
    parser.add_argument("--scenes", type=int, default=6, help="shards of --data to read (default 6)")
    parser.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                        help="keys laid over the checkpoint's config, as eval --set")
    args = parser.parse_args()
    if not args.bags and args.data is None:
        parser.error("give held-out bags, --data or both")
    predictor = MotionPredictor.from_checkpoint(args.checkpoint, overrides=set_overrides(args.set))
    if args.bags:
        model_breakdown(predictor, args.bags, args.every, group=args.group, presets=args.preset,
                        bands_from=args.bands_from)
    if args.data is not None:
        registration_breakdown(predictor.config, args.data, args.scenes, args.every)


if __name__ == "__main__":
    main()
