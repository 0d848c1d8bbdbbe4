"""What holding ground cells still (``model.ground_still_share``) costs per prediction: the shipped checkpoint with
and without it, timed round-robin on a bag's first real inputs, and the ground estimate alone.

Prints each p50, the ratio of the prediction with the step to the prediction without it, and the CPU.

    python bench/bench_ground_gate.py [BAG] [--checkpoint models/cpu-small] [--threads 1]

Without BAG a synthetic scene of 4 s is simulated first (about 15 s on 2 cores).
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import torch

from selfsup_motion_ros.core.cpu import describe_cpu
from selfsup_motion_ros.inference import InferenceSettings, MotionPredictor

from scenes import scene_inputs

REPO = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("bag", nargs="?", help="a bag with poses (default: a simulated 4 s scene)")
    parser.add_argument("--checkpoint", default=str(REPO / "models" / "cpu-small"))
    parser.add_argument("--threads", type=int, default=1, help="torch threads (the predictor's num_threads)")
    parser.add_argument("--frames", type=int, default=6, help="real inputs timed")
    parser.add_argument("--repeats", type=int, default=5, help="round-robin passes over the inputs")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    settings = InferenceSettings(num_threads=args.threads)
    held = MotionPredictor.from_checkpoint(args.checkpoint, settings=settings)
    if held.config.model.ground_still_share == 0:
        raise SystemExit(f"{args.checkpoint} does not hold ground cells still (model.ground_still_share: 0)")
    free = MotionPredictor.from_checkpoint(args.checkpoint, settings=settings,
                                           overrides={"model": {"ground_still_share": 0.0}})
    inputs = scene_inputs(args.bag, held.config, count=args.frames)

    times: dict[str, list[float]] = {"without": [], "with": [], "ground estimate alone": []}
    for _ in range(args.repeats):
        for frames in inputs:  # round-robin: both paths see the same load
            for name, call in (("without", lambda: free.predict(frames, stamp_ns=0, frame_id="base_link")),
                               ("with", lambda: held.predict(frames, stamp_ns=0, frame_id="base_link")),
                               ("ground estimate alone", lambda: held.ground_cells(frames[-1]))):
                started = time.perf_counter()
                call()
                times[name].append(time.perf_counter() - started)
    p50 = {name: statistics.median(t) * 1e3 for name, t in times.items()}
    points = statistics.median(len(frames[-1]) for frames in inputs)
    print(f"CPU {describe_cpu()}, {args.threads} thread(s), {len(inputs)} real inputs, ~{points:.0f} points in the "
          f"current sweep ({Path(args.checkpoint).name})")
    for name, ms in p50.items():
        print(f"{name:<22} p50 {ms:7.1f} ms")
    print(f"prediction with ground cells held still / without: {p50['with'] / p50['without']:.2f}x")


if __name__ == "__main__":
    main()
