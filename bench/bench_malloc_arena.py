"""What glibc's default malloc costs each prediction and training step, and what ``core.allocator``'s settings
give back, in the main thread (the offline commands) and in a worker thread (the nodes).

Each case runs in a fresh process (the allocator is set before threads start), on the same real sweeps, with one
torch thread as the nodes run:

- ``main thread`` / ``worker thread``: glibc's defaults (what the commands and nodes had before; the baseline is
  the main thread's),
- ``..., reusing freed memory``: after ``core.allocator.reuse_freed_memory`` (what every command and node does now).

Calls are ``MotionPredictor.predict`` of the shipped CPU model and supervised training steps (batch 2) of the same
model on the sweeps' ground truth. Prints, per case, the p50 [ms], the minor page faults per call and the arenas,
and the ratio of each worker case to the main thread's p50; the cases run round-robin ``--rounds`` times.

    python bench/bench_malloc_arena.py [BAG] [--calls 12] [--rounds 2]

Without BAG a synthetic scene of 4 s is simulated first (about 15 s on 2 cores). This process imports neither
torch nor rclpy: the cases are fresh interpreters started from it.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile

from child_scene import simulated_in_child

CASES = {"main thread": ("main", False), "worker thread": ("worker", False),
         "main thread, reusing freed memory": ("main", True), "worker thread, reusing freed memory": ("worker", True)}
KINDS = ("predict", "train step")


def _case(args: argparse.Namespace) -> None:
    """One case in this fresh process: print {"ms": [...], "faults_per_call": f, "arenas": n} as JSON."""
    import copy
    import resource
    import threading
    import time

    from selfsup_motion_ros.core.allocator import malloc_arena_count, reuse_freed_memory

    if args.reuse and not reuse_freed_memory():
        raise SystemExit("this C library takes no malloc settings (not glibc, or the user set them)")
    import torch

    from selfsup_motion_ros.config import load_config
    from selfsup_motion_ros.core.config import to_dict
    from selfsup_motion_ros.inference import InferenceSettings, MotionPredictor
    from selfsup_motion_ros.training.trainer import Trainer

    from scenes import SHIPPED, scene_samples

    torch.set_num_threads(1)
    predictor = MotionPredictor.from_checkpoint(SHIPPED, settings=InferenceSettings(num_threads=1))
    samples = scene_samples(args.bag, predictor.config, count=args.calls)
    if args.kind == "predict":
        def call(i: int) -> None:
            predictor.predict(samples[i % len(samples)].frames, stamp_ns=0, frame_id="base_link")
    else:
        config = load_config(overrides={**to_dict(predictor.config),
                                        "train": {"mode": "supervised", "batch_size": 2, "num_threads": 1}})
        trainer = Trainer(config, model=copy.deepcopy(predictor.trained_model), state_head_trained=True)

        def call(i: int) -> None:
            trainer.step([samples[i % len(samples)], samples[(i + 1) % len(samples)]])

    result = {}

    def run() -> None:
        for i in range(2):  # warm-up: the first calls allocate what later ones reuse
            call(i)
        faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        times = []
        for i in range(args.calls):
            started = time.perf_counter()
            call(i)
            times.append((time.perf_counter() - started) * 1e3)
        result.update(ms=times, faults_per_call=(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - faults)
                      / args.calls)

    if args.thread == "main":
        run()
    else:
        worker = threading.Thread(target=run)
        worker.start()
        worker.join()
    print(json.dumps({**result, "arenas": malloc_arena_count()}), flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("bag", nargs="?", help="bag of real sweeps (default: a simulated scene)")
    parser.add_argument("--calls", type=int, default=12, help="timed calls per case and round")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--case", nargs=3, metavar=("KIND", "THREAD", "ALLOCATOR"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.case:
        args.kind, args.thread, allocator = args.case
        args.kind = args.kind.replace("_", " ")
        args.reuse = allocator == "reuse"
        return _case(args)

    from selfsup_motion_ros.core.cpu import describe_cpu

    print(f"CPU: {describe_cpu()}; one torch thread per case")
    with tempfile.TemporaryDirectory() as tmp:
        bag = args.bag or simulated_in_child(tmp)
        results = {(kind, case): [] for kind in KINDS for case in CASES}
        faults, arenas = {}, {}
        for _ in range(args.rounds):
            for kind in KINDS:
                for case, (thread, reuse) in CASES.items():
                    out = subprocess.run([sys.executable, __file__, bag, "--calls", str(args.calls), "--case",
                                          kind.replace(" ", "_"), thread, "reuse" if reuse else "default"],
                                         check=True, capture_output=True, text=True).stdout
                    measured = json.loads(out.strip().splitlines()[-1])
                    results[kind, case] += measured["ms"]
                    faults.setdefault((kind, case), []).append(measured["faults_per_call"])
                    arenas[kind, case] = measured["arenas"]
    for kind in KINDS:
        baseline = statistics.median(results[kind, "main thread"])
        print(f"\n{kind} (shipped CPU model, {args.calls} calls x {args.rounds} rounds per case)")
        for case in CASES:
            p50 = statistics.median(results[kind, case])
            print(f"  {case:36s} p50 {p50:7.1f} ms  x{p50 / baseline:.2f} of the main thread's  "
                  f"{statistics.mean(faults[kind, case]):7.0f} minor faults / call  {arenas[kind, case]} arenas")


if __name__ == "__main__":
    main()
