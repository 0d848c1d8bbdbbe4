"""``selfsup-motion eval --checkpoint CKPT BAG...``: MotionNet's evaluation protocol on bags with ground truth.

Writes OUT/metrics.json and OUT/metrics.md (static / slow / fast mean and median L2 error at 1.0 s and 0.5 s), and
pictures: predicted vs ground-truth BEV flow for a few frames and the error by ground-truth speed.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from selfsup_motion_ros.commands.options import add_preset_option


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
    parser.add_argument("--precision", choices=("fp32", "bf16"), default="fp32", help="inference precision")
    parser.add_argument("--runtime", choices=("torch", "onnxruntime"), default="torch",
                        help="run the network in torch or, exported to ONNX, in ONNX Runtime")
    add_preset_option(parser)


def run(args: argparse.Namespace) -> int:
    from collections import Counter

    import numpy as np

    from selfsup_motion_ros.core.config import load_config
    from selfsup_motion_ros.core.config import to_dict
    from selfsup_motion_ros.eval_pictures import error_by_speed, flow_comparison
    from selfsup_motion_ros.evaluation import SpeedBins, comparison_lines, gt_samples, metrics_table
    from selfsup_motion_ros.inference import InferenceSettings, MotionPredictor, input_offsets_s
    from selfsup_motion_ros.model.metrics import MotionMetrics

    names = args.name or [Path(c).parent.name if Path(c).is_file() else Path(c).name for c in args.checkpoint]
    if len(names) != len(args.checkpoint):
        raise ValueError(f"{len(names)} names for {len(args.checkpoint)} checkpoints")
    given = load_config(args.config, presets=args.preset)
    # The topic names are the bag's (its rig's), not the model's: with --config they come from there.
    bag_sections = {"eval": to_dict(given.eval),
                    **({"topics": to_dict(given.topics)} if args.config or args.preset else {})}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    settings = InferenceSettings(precision=args.precision, runtime=args.runtime)
    samples_by_input: dict[tuple, list] = {}
    results, curves, accumulated = {}, {}, {}
    for name, checkpoint in zip(names, args.checkpoint):
        predictor = MotionPredictor.from_checkpoint(checkpoint, settings=settings)
        config = load_config(overrides={**to_dict(predictor.config), **bag_sections})
        key = (input_offsets_s(config), config.grid)
        if key not in samples_by_input:
            skipped: Counter[str] = Counter()
            samples_by_input[key] = [s for bag in args.bags for s in gt_samples(bag, config, skipped=skipped)]
            if skipped:
                print(f"sweeps passed over: {dict(skipped)}")
        samples = samples_by_input[key]
        if not samples:
            raise ValueError(f"no evaluable sweeps in {args.bags} (ground truth, poses and 1 s of history needed)")
        metrics = MotionMetrics(static_rule=config.eval.static_rule)
        bins = SpeedBins()
        horizons = predictor.config.model.horizons_s
        at_1s = list(horizons).index(1.0)
        picture_every = max(1, len(samples) // max(args.pictures, 1))
        for i, sample in enumerate(samples):
            pred = predictor.predict(sample.frames, stamp_ns=sample.stamp_ns, frame_id="base_link").displacement
            metrics.update(pred=np.moveaxis(pred, -1, 1), pred_horizons_s=horizons,
                           gt=np.moveaxis(sample.displacement, -1, 1), gt_horizons_s=sample.horizons_s,
                           occupied=sample.non_empty, valid=sample.valid, stamp_ns=sample.stamp_ns)
            bins.update(pred_1s=pred[at_1s], sample=sample)
            if args.pictures and i % picture_every == 0 and i // picture_every < args.pictures:
                flow_comparison(out / f"flow_{name}_{i // picture_every}.png", pred=pred[at_1s],
                                gt=sample.displacement[list(sample.horizons_s).index(1.0)],
                                occupied=sample.non_empty, valid=sample.valid, grid=config.grid,
                                title=f"{name}: sweep at {sample.stamp_ns / 1e9:.2f} s ({predictor.checkpoint_id})")
        results[name] = {"checkpoint": predictor.checkpoint_id, **metrics.compute()}
        accumulated[name] = metrics
        curves[name] = bins.curve()
        print(f"{name}: {metrics.frames} frames evaluated")
    (out / "metrics.json").write_text(json.dumps(results, indent=2))
    table = "\n\n".join(f"At {h:.1f} s (L2 error [m]):\n\n" + metrics_table(results, horizon_s=h) for h in (1.0, 0.5))
    if len(accumulated) > 1:
        keys = {tuple(m.stamps) for m in accumulated.values()}
        if len(keys) == 1:  # paired only where every checkpoint saw the same frames (same input offsets and grid)
            table += ("\n\nAgainst the first checkpoint, on the same frames (1.0 s):\n\n"
                      + "\n".join(comparison_lines(accumulated)))
    (out / "metrics.md").write_text(f"# Evaluation on {', '.join(Path(b).name for b in args.bags)}\n\n{table}\n")
    error_by_speed(out / "error_by_speed.png", curves, title="error by ground-truth speed")
    print(table)
    return 0
