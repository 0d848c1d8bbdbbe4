"""The predictor's hot path on real sweeps: one whole prediction (points -> pillars -> BEV maps -> network ->
displacement grid, ground cells held still) of a checkpoint, the path as it was before it was profiled against
the package's path now, timed round-robin so both see the same machine load; then each part of today's path.

The baseline (bench/previous_path.py) is the path of revision e58027c where it changed since: a finiteness test
per row, two boolean compactions of the points, the pillar ranking by two stable sorts, the point features by
stack and cat, the ReLU applied to every point before the pillar max, a contiguous copy of the BEV maps,
contiguous (not channels-last) convolutions, the current sweep's cells by a numpy round trip, and the ground
estimate on strided (N, 2) arrays with ``np.nanmedian`` and a masked bilinear interpolation.

    python bench/bench_predict_path.py [BAG] [--checkpoint models/cpu-small] [--threads 2] [--layout channels_last]

Without BAG a synthetic scene of 4 s is simulated first (about 15 s on 2 cores).
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from selfsup_motion_ros.core.cpu import describe_cpu
from selfsup_motion_ros.inference import InferenceSettings, MotionPredictor
from selfsup_motion_ros.model.inputs import pack_sweeps

from previous_path import PreviousPillarNet, PreviousPredictor, previous_ground
from scenes import scene_inputs

REPO = Path(__file__).resolve().parents[1]


def timed(call, times: list[float]):
    started = time.perf_counter()
    out = call()
    times.append(time.perf_counter() - started)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("bag", nargs="?", help="a bag with poses (default: a simulated 4 s scene)")
    parser.add_argument("--checkpoint", default=str(REPO / "models" / "cpu-small"))
    parser.add_argument("--threads", type=int, default=2, help="torch threads")
    parser.add_argument("--layout", choices=("channels_last", "contiguous"), default="channels_last",
                        help="today's convolution layout (the predictor's runtime: auto measures both)")
    parser.add_argument("--frames", type=int, default=6, help="real inputs timed")
    parser.add_argument("--repeats", type=int, default=8, help="round-robin passes over the inputs")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    now = MotionPredictor.from_checkpoint(
        args.checkpoint, settings=InferenceSettings(channels_last=args.layout == "channels_last"))
    before = now.with_settings(InferenceSettings(channels_last=False))
    before.__class__ = PreviousPredictor
    before._model.model.encoder.__class__ = PreviousPillarNet
    inputs = scene_inputs(args.bag, now.config, count=args.frames)

    def predict_before(frames):
        with previous_ground():
            return before.predict(frames, stamp_ns=0, frame_id="base_link")

    worst = 0.0
    for frames in inputs:  # warm-up, and the two paths must agree
        a, b = predict_before(frames), now.predict(frames, stamp_ns=0, frame_id="base_link")
        worst = max(worst, float(np.abs(a.displacement - b.displacement).max()))
    times: dict[str, list[float]] = {"before": [], "now": []}
    parts: dict[str, list[float]] = {name: [] for name in
                                     ("pack sweeps", "pillar inputs", "pillar max + maps", "network", "cell states")}
    encoder, network = now._model.model.encoder, now._model.net
    for _ in range(args.repeats):
        for frames in inputs:
            timed(lambda: predict_before(frames), times["before"])
            timed(lambda: now.predict(frames, stamp_ns=0, frame_id="base_link"), times["now"])
            with torch.inference_mode():
                points, index = timed(lambda: pack_sweeps([frames]), parts["pack sweeps"])
                features, pillar, (h, w) = timed(lambda: encoder.pillar_inputs(points, index, 1),
                                                 parts["pillar inputs"])
                bev = timed(lambda: encoder.encode(features, pillar, batch_size=1, height=h, width=w),
                            parts["pillar max + maps"])
                timed(lambda: network(bev), parts["network"])
            timed(lambda: now._cell_states(frames[-1]), parts["cell states"])
    p50 = {name: statistics.median(t) * 1e3 for name, t in {**times, **parts}.items()}
    p95 = {name: float(np.percentile(t, 95)) * 1e3 for name, t in times.items()}
    least = {name: min(t) * 1e3 for name, t in times.items()}  # the least disturbed run: the cores are shared
    points = statistics.median(sum(len(f) for f in frames) for frames in inputs)
    print(f"CPU {describe_cpu()}, {args.threads} thread(s), {len(inputs)} real inputs x {args.repeats}, "
          f"~{points:.0f} points in the 3 sweeps ({Path(args.checkpoint).name}), today's layout {args.layout}")
    for name in times:
        print(f"whole prediction {name:<7} p50 {p50[name]:7.1f} ms  p95 {p95[name]:7.1f} ms  min {least[name]:7.1f} ms")
    print(f"speed-up: {p50['before'] / p50['now']:.2f}x; max |difference| {worst:.2e} m")
    for name in parts:
        print(f"  part: {name:<18} p50 {p50[name]:7.2f} ms")


if __name__ == "__main__":
    main()
