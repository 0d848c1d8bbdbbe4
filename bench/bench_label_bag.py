"""Labelling a bag's windows as the labeler node does, per labelled sweep: the camera frames a window pairs
decoded, the sweep labelled with every camera, the window assembled (``labels.offline.label_bag``, the node's
window builder), against the 0.5 s that a window stride gives it online. Paths compared round-robin in one run,
so that each sees the same machine load:

- ``previous``: the images decoded in full and the flow at its scale of them (``labels.flow.max_sweep_pixels: 0``,
  the path before the sweep's pixels were limited);
- ``width cap``: as ``previous``, with the flow and SLIC capped at 480 / 240 px wide (``max_width``, the setting
  docs/benchmarks.md recommended for 1920 x 1080 cameras before);
- ``default``: the configuration's defaults (a rig with more flow pixels than ``max_sweep_pixels`` labelled on
  images shrunk by a power of two, JPEGs decoded at that size).

Each path labels the whole bag (give a short one); the bag's reading (deserialisation, the deferred frames) is
timed alone and taken off each path's time.

    python bench/bench_label_bag.py [BAG] [--config C] [--rounds 3] [--threads 1]

Without BAG a 5 s scene of six 1920 x 1080 cameras is simulated first (about a minute on 2 cores); the one of
docs/benchmarks.md: ``selfsup-motion simulate --seed 101 --duration 8 --resolution 1920x1080 --out
bags/generated/hd-101``.
"""

from __future__ import annotations

import argparse
import collections
import statistics
import tempfile
import time
from pathlib import Path

import cv2

from selfsup_motion_ros.config import load_config
from selfsup_motion_ros.core.cpu import describe_cpu
from selfsup_motion_ros.data.bag import BagReader
from selfsup_motion_ros.data.simulated import simulate_to_bag
from selfsup_motion_ros.labels.offline import BagLabelling, label_bag
from selfsup_motion_ros.labels.pipeline import STAGES

PATHS = {
    "previous": {"labels": {"flow": {"max_sweep_pixels": 0}}},
    "width cap": {"labels": {"flow": {"max_sweep_pixels": 0, "max_width": 480}, "pieces": {"max_width": 240}}},
    "default": {},
}


def read_only(bag: str, config) -> float:
    """Seconds to read every message of ``bag`` (nothing decoded)."""
    started = time.perf_counter()
    with BagReader(bag, topics=config.topics.in_root()) as reader:
        collections.deque(reader.messages(), maxlen=0)  # read, keep nothing
    return time.perf_counter() - started


def label_once(bag: str, config) -> tuple[float, BagLabelling]:
    """Seconds to label every window of ``bag``, and what the labelling did."""
    result = BagLabelling(None, None, (), ())
    started = time.perf_counter()
    collections.deque(label_bag(bag, config, progress=False, result=result), maxlen=0)  # label, keep nothing
    return time.perf_counter() - started, result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("bag", nargs="?", help="a bag with cameras (default: a simulated 5 s scene, six 1920 x 1080 "
                                                "cameras)")
    parser.add_argument("--config", help="YAML configuration the paths are laid over (default: the defaults)")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1, help="OpenCV threads (the online labeler node's: 1)")
    args = parser.parse_args()
    if args.bag is not None:
        run(args, args.bag)
        return
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / "hd-11"
        simulate_to_bag(load_config(overrides={"sim": {"resolution": [1920, 1080]}}), seed=11, duration_s=5.0,
                        out=bag)
        run(args, str(bag))


def run(args: argparse.Namespace, bag: str) -> None:
    """The benchmark of ``args`` on ``bag``."""
    cv2.setNumThreads(args.threads)
    configs = {name: load_config(args.config, overrides=over) for name, over in PATHS.items()}
    print(f"{describe_cpu()}; OpenCV threads {args.threads}; {bag}")
    budget_s = configs["default"].labels.window.stride  # one newly labelled sweep per window
    per_sweep = {name: [] for name in PATHS}
    stages = {name: {} for name in PATHS}
    reading = []
    for round_index in range(args.rounds):
        reading.append(read_only(bag, configs["default"]))
        for name, config in configs.items():
            seconds, result = label_once(bag, config)
            labelled = max(result.builder.stats.sweeps_labelled, 1)
            per_sweep[name].append((seconds - reading[-1]) / labelled)
            for stage in STAGES:
                stages[name].setdefault(stage, []).append(result.labeler.timer.seconds[stage] / labelled)
            if round_index == 0:
                flow = result.builder.labeler.config.flow
                print(f"  {name}: {labelled} sweeps labelled, {result.windows} windows, flow at scale "
                      f"{flow.scale}, max width {flow.max_width or '-'}, max sweep pixels "
                      f"{flow.max_sweep_pixels or '-'}")
    print(f"reading the bag alone: {statistics.median(reading):.2f} s (median of {args.rounds}), taken off below")
    base = statistics.median(per_sweep["previous"])
    for name in PATHS:
        median = statistics.median(per_sweep[name])
        parts = ", ".join(f"{stage} {statistics.median(v) * 1000:.0f}" for stage, v in stages[name].items())
        other = median - sum(statistics.median(v) for v in stages[name].values())
        print(f"{name:>10s}: {median * 1000:6.0f} ms per labelled sweep (x{base / median:.2f} the previous path; "
              f"{median / budget_s:.2f} of the {budget_s} s budget) = {parts}, decoding and the rest "
              f"{other * 1000:.0f} ms")


if __name__ == "__main__":
    main()
