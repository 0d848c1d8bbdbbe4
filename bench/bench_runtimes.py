"""Every inference runtime and precision side by side, on the predictor's whole path (points -> pillars -> maps ->
network -> displacement grid, ground cells held still) and real sweeps, in one run.

Paths: torch eager fp32 (the baseline: BatchNorm as trained), torch with BatchNorm folded, the same channels-last,
ONNX Runtime fp32, ONNX Runtime int8 (static QDQ quantisation calibrated on ``--calibration-sweeps`` sweeps of
CALIBRATION_BAG, no labels) and torch bf16 autocast where the CPU computes bf16 natively (``--force-bf16`` to time the
emulated path anyway; it takes minutes a call). All paths predict round-robin on the same inputs, so each sees the
same machine load. Printed per path: p50 / p95 latency, the speed-up over eager, the largest and the mean
displacement difference from eager over the occupied cells [m], and for the trained checkpoint MotionNet's protocol
on every evaluable sweep of the EVAL_BAGs (static / slow / fast mean at 1.0 s) with the change from eager.

Models: ``--checkpoint`` (default the shipped CPU model) and, with ``--full``, the paper-sized network (256 x 256
cells of 0.25 m, width 1; untrained, so timed and compared with eager, not evaluated). Without bags, two
synthetic scenes of 4 s are simulated (seed 12 to calibrate, seed 11 to evaluate).

    python bench/bench_runtimes.py [CALIBRATION_BAG EVAL_BAG ...] [--threads 2] [--full] [--repeats 3]
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from selfsup_motion_ros.config import load_config
from selfsup_motion_ros.core.cpu import describe_cpu, has_native_bf16
from selfsup_motion_ros.evaluation.protocol import checkpoint_metrics
from selfsup_motion_ros.inference import InferenceSettings, MotionPredictor
from selfsup_motion_ros.model.builder import build_model
from selfsup_motion_ros.model.metrics import GROUPS

from scenes import scene_inputs, scene_samples

REPO = Path(__file__).resolve().parents[1]
BASELINE = "torch eager fp32"


def inference_paths(*, threads: int, bf16: bool) -> dict[str, InferenceSettings]:
    """The paths compared, by name; the first is the baseline."""
    paths = {BASELINE: InferenceSettings(fold_bn=False),
             "torch fold-bn fp32": InferenceSettings(),
             "torch fold-bn channels-last fp32": InferenceSettings(channels_last=True),
             "onnxruntime fp32": InferenceSettings(runtime="onnxruntime", num_threads=threads),
             "onnxruntime int8": InferenceSettings(runtime="onnxruntime", precision="int8", num_threads=threads)}
    if bf16:
        paths["torch bf16 autocast"] = InferenceSettings(precision="bf16")
    return paths


def predictors(trained: MotionPredictor, paths: dict[str, InferenceSettings],
               calibration: list[list[np.ndarray]]) -> dict[str, MotionPredictor]:
    """``trained``'s model on each path (int8 calibrated on the ``calibration`` input frames)."""
    return {name: trained.with_settings(settings, calibration=calibration if settings.precision == "int8" else ())
            for name, settings in paths.items()}


def timed_and_compared(named: dict[str, MotionPredictor], inputs: list[list[np.ndarray]], *,
                       repeats: int) -> dict[str, dict[str, float]]:
    """Per path: p50 / p95 latency [ms] of ``predict`` round-robin over ``inputs`` (the comparison pass before it
    warms every path up), and the max / mean displacement difference [m] from the baseline over the occupied cells
    of those inputs."""
    reference = [named[BASELINE].predict(frames, stamp_ns=0, frame_id="base_link") for frames in inputs]
    stats: dict[str, dict[str, float]] = {}
    for name, predictor in named.items():
        differences = []
        for frames, expected in zip(inputs, reference):
            motion = predictor.predict(frames, stamp_ns=0, frame_id="base_link")
            differences.append(np.linalg.norm(motion.displacement - expected.displacement, axis=-1)[:, expected.valid])
        difference = np.concatenate(differences, axis=None)
        stats[name] = {"max_m": float(difference.max()), "mean_m": float(difference.mean())}
    times: dict[str, list[float]] = {name: [] for name in named}
    for _ in range(repeats):
        for frames in inputs:
            for name, predictor in named.items():
                started = time.perf_counter()
                predictor.predict(frames, stamp_ns=0, frame_id="base_link")
                times[name].append(time.perf_counter() - started)
    for name, values in times.items():
        stats[name]["p50_ms"] = statistics.median(values) * 1e3
        stats[name]["p95_ms"] = float(np.percentile(values, 95)) * 1e3
    return stats


def print_table(title: str, stats: dict[str, dict[str, float]], errors: dict[str, dict[str, float]] | None) -> None:
    base = stats[BASELINE]["p50_ms"]
    print(f"\n{title}")
    header = f"{'path':34s} {'p50 ms':>8s} {'p95 ms':>8s} {'speed-up':>9s} {'max|d| m':>9s} {'mean|d| m':>10s}"
    if errors:
        header += "   " + "   ".join(f"{group + ' m':>16s}" for group in GROUPS)
    print(header)
    for name, s in stats.items():
        line = (f"{name:34s} {s['p50_ms']:8.1f} {s['p95_ms']:8.1f} {base / s['p50_ms']:8.2f}x "
                f"{s['max_m']:9.2e} {s['mean_m']:10.2e}")
        if errors:
            for group in GROUPS:
                value, reference = errors[name][f"{group}/mean_1.0s"], errors[BASELINE][f"{group}/mean_1.0s"]
                change = f"{(value - reference) / reference * 100:+.1f}%" if reference > 0 else f"{value:+.3f}"
                line += f"   {value:8.4f} ({change:>6s})"
        print(line)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("bags", nargs="*", metavar="BAG",
                        help="the calibration bag, then the bags to evaluate on (default: two simulated scenes)")
    parser.add_argument("--checkpoint", default=str(REPO / "models" / "cpu-small"))
    parser.add_argument("--calibration-sweeps", type=int, default=16)
    parser.add_argument("--timed-sweeps", type=int, default=8, help="inputs timed per round (and compared)")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--full", action="store_true", help="also the paper-sized network (untrained)")
    parser.add_argument("--force-bf16", action="store_true", help="bf16 autocast even without native bf16")
    args = parser.parse_args()
    if len(args.bags) == 1:
        parser.error("give a calibration bag and at least one bag to evaluate on, or no bag")
    torch.set_num_threads(args.threads)
    bf16 = has_native_bf16() or args.force_bf16
    print(f"CPU {describe_cpu()}, {args.threads} thread(s)"
          + ("" if bf16 else "; bf16 skipped: no native bf16 (AMX / AVX512-BF16) on this CPU"))
    calibration_bag, eval_bags = (args.bags[0], args.bags[1:]) if args.bags else (None, [None])
    paths = inference_paths(threads=args.threads, bf16=bf16)

    trained = MotionPredictor.from_checkpoint(args.checkpoint)
    named = predictors(trained, paths, scene_inputs(calibration_bag, trained.config,
                                                    count=args.calibration_sweeps, seed=12))
    samples = [s for bag in eval_bags for s in scene_samples(bag, trained.config)]
    stats = timed_and_compared(named, [s.frames for s in samples[:args.timed_sweeps]], repeats=args.repeats)
    errors = {name: checkpoint_metrics(p, samples, static_rule=p.config.eval.static_rule).compute()
              for name, p in named.items()}
    print_table(f"{args.checkpoint} ({trained.checkpoint_id}): {len(samples)} sweeps evaluated, mean error at 1.0 s "
                f"(change from eager)", stats, errors)

    if args.full:
        config = load_config()
        full = MotionPredictor(build_model(config.model, config.grid), config=config, checkpoint_id="untrained")
        named = predictors(full, paths, scene_inputs(calibration_bag, config, count=4, seed=12))
        stats = timed_and_compared(named, scene_inputs(eval_bags[0], config, count=4), repeats=args.repeats)
        print_table("paper-sized model (256 x 256 cells of 0.25 m, width 1, untrained)", stats, None)


if __name__ == "__main__":
    main()
