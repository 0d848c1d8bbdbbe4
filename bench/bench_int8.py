"""int8 post-training quantisation of the network (ONNX Runtime static QDQ: per-channel int8 weights, uint8
activations, VNNI where the CPU has it): speed against fp32 ONNX Runtime in the same run, and what it does to the
held-out errors of MotionNet's protocol.

The shipped CPU model's network (after the encoder, as the package's ONNX Runtime runtime runs it) is calibrated on
the BEV maps of ``--calibration-sweeps`` sweeps of CALIBRATION_BAG (inputs only, no labels), then timed
round-robin against its fp32 graph on EVAL_BAG's sweeps and evaluated there (static / slow / fast mean at 1.0 s,
the ground step after both). With ``--full`` the paper-sized network (untrained, random BEV maps) is timed too.

    python bench/bench_int8.py CALIBRATION_BAG EVAL_BAG [EVAL_BAG ...] [--threads 1] [--full]
"""

from __future__ import annotations

import argparse
import itertools
import statistics
import time
from pathlib import Path

import numpy as np
import onnxruntime
import torch

from selfsup_motion_ros.config import load_config
from selfsup_motion_ros.core.cpu import describe_cpu
from selfsup_motion_ros.data.gt_samples import gt_samples
from selfsup_motion_ros.evaluation.protocol import accumulate
from selfsup_motion_ros.inference import MotionPredictor
from selfsup_motion_ros.model.builder import build_model
from selfsup_motion_ros.model.inputs import pack_sweeps
from selfsup_motion_ros.model.metrics import GROUPS
from selfsup_motion_ros.model.onnx_export import _frozen_copy, int8_network_bytes, onnx_bytes

REPO = Path(__file__).resolve().parents[1]


def sessions(model, calibration: list[np.ndarray], threads: int) -> dict[str, onnxruntime.InferenceSession]:
    """fp32 and int8 ONNX Runtime sessions of ``model``'s network on (1, T, C, H, W) BEV maps."""
    options = onnxruntime.SessionOptions()
    options.intra_op_num_threads = threads
    options.log_severity_level = 3
    graphs = {"fp32": onnx_bytes(model, after_encoder=True), "int8": int8_network_bytes(model, calibration)}
    return {name: onnxruntime.InferenceSession(graph, options, providers=["CPUExecutionProvider"])
            for name, graph in graphs.items()}


def p50_ms(named: dict[str, onnxruntime.InferenceSession], maps: list[np.ndarray], repeats: int) -> dict[str, float]:
    times: dict[str, list[float]] = {name: [] for name in named}
    for _ in range(repeats):
        for bev in maps:
            for name, session in named.items():  # round-robin: both see the same load
                started = time.perf_counter()
                session.run(None, {"bev": bev})
                times[name].append(time.perf_counter() - started)
    return {name: statistics.median(t) * 1e3 for name, t in times.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("calibration_bag")
    parser.add_argument("eval_bags", nargs="+")
    parser.add_argument("--checkpoint", default=str(REPO / "models" / "cpu-small"))
    parser.add_argument("--calibration-sweeps", type=int, default=16)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--full", action="store_true", help="also time the paper-sized network (untrained)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"CPU {describe_cpu()}, {args.threads} thread(s)")

    predictor = MotionPredictor.from_checkpoint(args.checkpoint)
    frozen = _frozen_copy(predictor.trained_model)

    def maps_of(frames: list[np.ndarray]) -> np.ndarray:
        with torch.inference_mode():
            return frozen.encoder(*pack_sweeps([frames]), 1).numpy()

    calibration = [maps_of(s.frames) for s in itertools.islice(
        gt_samples(args.calibration_bag, predictor.config, progress=False), args.calibration_sweeps)]
    named = sessions(predictor.trained_model, calibration, args.threads)
    samples = [s for bag in args.eval_bags for s in gt_samples(bag, predictor.config, progress=False)]
    maps = [maps_of(s.frames) for s in samples]
    timed = p50_ms(named, maps[:8], args.repeats)
    print(f"shipped CPU model's network, {len(calibration)} calibration sweeps of {Path(args.calibration_bag).name}: "
          f"fp32 {timed['fp32']:.1f} ms, int8 {timed['int8']:.1f} ms p50 ({timed['fp32'] / timed['int8']:.2f}x)")
    index = {id(s): i for i, s in enumerate(samples)}
    errors = {}
    for name, session in named.items():
        def predict(sample, session=session):
            out = session.run(None, {"bev": maps[index[id(sample)]]})[0][0]  # (K, 2, H, W)
            return predictor.hold_ground_still(np.moveaxis(out, 1, -1), sample.frames[-1])

        errors[name] = accumulate(predict, samples, horizons_s=predictor.config.model.horizons_s).compute()
    print(f"mean error at 1.0 s on {len(samples)} sweeps of {', '.join(Path(b).name for b in args.eval_bags)}:")
    for group in GROUPS:
        key = f"{group}/mean_1.0s"
        a, b = errors["fp32"][key], errors["int8"][key]
        change = f"{(b - a) / a * 100:+.1f} %" if a > 0 else f"{b - a:+.4f} m"
        print(f"  {group:<7} fp32 {a:.4f} m, int8 {b:.4f} m ({change})")

    if args.full:
        config = load_config()
        full = build_model(config.model, config.grid).eval()
        rng = np.random.default_rng(0)
        shape = (1, full.encoder.num_frames, full.encoder.out_channels, *config.grid.shape)
        random_maps = [(rng.random(shape) * (rng.random((1, 1, 1, *config.grid.shape)) < 0.1)).astype(np.float32)
                       for _ in range(6)]
        timed = p50_ms(sessions(full, random_maps[:3], args.threads), random_maps[3:], args.repeats)
        print(f"paper-sized network (256 x 256, width 1, untrained): fp32 {timed['fp32']:.1f} ms, int8 "
              f"{timed['int8']:.1f} ms p50 ({timed['fp32'] / timed['int8']:.2f}x)")


if __name__ == "__main__":
    main()
