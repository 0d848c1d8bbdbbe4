"""int8 post-training quantisation of the network (``precision: int8``: ONNX Runtime static QDQ, per-channel int8
weights, uint8 activations, VNNI where the CPU has it): speed against fp32 ONNX Runtime in the same run, and what
it does to the errors of MotionNet's protocol.

The shipped CPU model is calibrated on the inputs of ``--calibration-sweeps`` sweeps of CALIBRATION_BAG (no labels),
then both precisions predict (the whole path, encoder and ground step included) round-robin on EVAL_BAG's sweeps and
are evaluated there (static / slow / fast mean at 1.0 s). With ``--full`` the paper-sized network (untrained) is
timed too. Without bags, two synthetic scenes of 4 s are simulated (seed 12 to calibrate, seed 11 to evaluate).

    python bench/bench_int8.py [CALIBRATION_BAG EVAL_BAG ...] [--threads 1] [--full]
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import torch

from selfsup_motion_ros.config import load_config
from selfsup_motion_ros.core.cpu import describe_cpu
from selfsup_motion_ros.evaluation.protocol import checkpoint_metrics
from selfsup_motion_ros.inference import InferenceSettings, MotionPredictor
from selfsup_motion_ros.model.builder import build_model
from selfsup_motion_ros.model.metrics import GROUPS

from scenes import scene_inputs, scene_samples

REPO = Path(__file__).resolve().parents[1]


def precisions(predictor: MotionPredictor, calibration, threads: int) -> dict[str, MotionPredictor]:
    """``predictor``'s model in ONNX Runtime at fp32 and at int8 calibrated on ``calibration`` inputs."""
    fp32 = InferenceSettings(runtime="onnxruntime", num_threads=threads)
    return {"fp32": predictor.with_settings(fp32),
            "int8": predictor.with_settings(InferenceSettings(runtime="onnxruntime", precision="int8",
                                                              num_threads=threads), calibration=calibration)}


def p50_ms(named: dict[str, MotionPredictor], inputs, repeats: int) -> dict[str, float]:
    times: dict[str, list[float]] = {name: [] for name in named}
    for _ in range(repeats):
        for frames in inputs:
            for name, predictor in named.items():  # round-robin: both see the same load
                started = time.perf_counter()
                predictor.predict(frames, stamp_ns=0, frame_id="base_link")
                times[name].append(time.perf_counter() - started)
    return {name: statistics.median(t) * 1e3 for name, t in times.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("bags", nargs="*", metavar="BAG",
                        help="the calibration bag, then the bags to evaluate on (default: two simulated scenes)")
    parser.add_argument("--checkpoint", default=str(REPO / "models" / "cpu-small"))
    parser.add_argument("--calibration-sweeps", type=int, default=16)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--full", action="store_true", help="also time the paper-sized network (untrained)")
    args = parser.parse_args()
    if len(args.bags) == 1:
        parser.error("give a calibration bag and at least one bag to evaluate on, or no bag")
    torch.set_num_threads(args.threads)
    print(f"CPU {describe_cpu()}, {args.threads} thread(s)")
    calibration_bag, eval_bags = (args.bags[0], args.bags[1:]) if args.bags else (None, [None])

    predictor = MotionPredictor.from_checkpoint(args.checkpoint)
    calibration = scene_inputs(calibration_bag, predictor.config, count=args.calibration_sweeps, seed=12)
    named = precisions(predictor, calibration, args.threads)
    samples = [s for bag in eval_bags for s in scene_samples(bag, predictor.config)]
    timed = p50_ms(named, [s.frames for s in samples[:8]], args.repeats)
    print(f"shipped CPU model, {len(calibration)} calibration sweeps: prediction fp32 {timed['fp32']:.1f} ms, int8 "
          f"{timed['int8']:.1f} ms p50 ({timed['fp32'] / timed['int8']:.2f}x)")
    errors = {name: checkpoint_metrics(p, samples, static_rule=p.config.eval.static_rule).compute()
              for name, p in named.items()}
    print(f"mean error at 1.0 s on {len(samples)} sweeps:")
    for group in GROUPS:
        key = f"{group}/mean_1.0s"
        a, b = errors["fp32"][key], errors["int8"][key]
        change = f"{(b - a) / a * 100:+.1f} %" if a > 0 else f"{b - a:+.4f} m"
        print(f"  {group:<7} fp32 {a:.4f} m, int8 {b:.4f} m ({change})")

    if args.full:
        config = load_config()
        full = MotionPredictor(build_model(config.model, config.grid), config=config, checkpoint_id="untrained")
        inputs = scene_inputs(eval_bags[0], config, count=4)
        timed = p50_ms(precisions(full, scene_inputs(calibration_bag, config, count=4, seed=12), args.threads),
                       inputs, args.repeats)
        print(f"paper-sized model (256 x 256, width 1, untrained): prediction fp32 {timed['fp32']:.1f} ms, int8 "
              f"{timed['int8']:.1f} ms p50 ({timed['fp32'] / timed['int8']:.2f}x)")


if __name__ == "__main__":
    main()
