"""What ``runtime: auto`` chooses, timed on synthetic warm-up frames (how it chose before) and on a bag's first real
input (how the predictor chooses now), and what each choice then costs per prediction on the real sweeps (paths: ``inference.candidate_paths``).

For the shipped checkpoint (or ``--checkpoint``) on ``--threads`` cores: ``inference.fastest_runtime`` on
``warm_up_frames`` (2,000 uniform points per frame) and on the first evaluable input of the bag, then every runtime
timed round-robin on the bag's first ``--frames`` inputs. Prints each runtime's p50 on the real inputs, both picks
and the ratio of the warm-up pick's p50 to the real-input pick's (1.00 = both picked the same).

    python bench/bench_runtime_auto.py [BAG] [--checkpoint models/cpu-small] [--threads 1] [--preset rig-b]

Without BAG a synthetic scene of 4 s is simulated first (about 15 s on 2 cores).
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import torch

from selfsup_motion_ros.config import load_config
from selfsup_motion_ros.core.config import to_dict
from selfsup_motion_ros.core.cpu import describe_cpu
from selfsup_motion_ros.inference import (InferenceSettings, MotionPredictor, candidate_paths, fastest_runtime,
                                          path_name)

from scenes import scene_inputs

REPO = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("bag", nargs="?", help="a bag of the rig (default: a simulated 4 s scene)")
    parser.add_argument("--checkpoint", default=str(REPO / "models" / "cpu-small"))
    parser.add_argument("--threads", type=int, default=1, help="torch threads (the predictor's num_threads)")
    parser.add_argument("--frames", type=int, default=6, help="real inputs timed per runtime")
    parser.add_argument("--repeats", type=int, default=3, help="round-robin passes over the real inputs")
    parser.add_argument("--preset", action="append", default=[], help="config preset of the bag's rig")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    base = MotionPredictor.from_checkpoint(args.checkpoint, settings=InferenceSettings(num_threads=args.threads))
    rig = load_config(presets=args.preset)  # the bag's topics and frames; grid and model from the checkpoint
    config = load_config(overrides={**to_dict(base.config), "topics": to_dict(rig.topics)})
    inputs = scene_inputs(args.bag, config, count=args.frames, presets=tuple(args.preset))

    picks = {}
    for name, frames in (("warm-up frames", None), ("first real input", inputs[0])):
        chosen, measured = fastest_runtime(base, frames=frames)
        picks[name] = path_name(chosen.settings)
        print(f"auto on {name}: {measured} ms -> {picks[name]}")

    predictors = {name: base if settings == base.settings else base.with_settings(settings)
                  for name, settings in candidate_paths(base.settings).items()}
    times: dict[str, list[float]] = {name: [] for name in predictors}
    for _ in range(args.repeats):
        for frames in inputs:
            for runtime, predictor in predictors.items():  # round-robin: every runtime sees the same load
                started = time.perf_counter()
                predictor.predict(frames, stamp_ns=0, frame_id="base_link")
                times[runtime].append(time.perf_counter() - started)
    p50 = {r: statistics.median(t) * 1e3 for r, t in times.items()}
    points = statistics.median(sum(len(f) for f in frames) for frames in inputs)
    print(f"\nCPU {describe_cpu()}, {args.threads} thread(s), {len(inputs)} real inputs of ~{points:.0f} points "
          f"({Path(args.checkpoint).name})")
    print("path                  p50 ms on real inputs")
    for runtime, ms in p50.items():
        print(f"{runtime:<21} {ms:8.1f}")
    warm, real = picks["warm-up frames"], picks["first real input"]
    print(f"pick on warm-up frames: {warm} ({p50[warm]:.1f} ms); pick on the first real input: {real} "
          f"({p50[real]:.1f} ms); ratio {p50[warm] / p50[real]:.2f}x")


if __name__ == "__main__":
    main()
