"""What a neighbour's BLAS threads cost the predictor on a small machine, and what ``core.thread_pools`` gives back.

The predictor predicts on one torch thread while a neighbour process, niced by 10 as the launch file nices the
labeler, transforms point clouds the way the labeler and trainer do (``core.geometry.transform_points`` on
``--points`` points, over and over). OpenBLAS splits even these (N, 3) x (3, 3) products over every core, so the
neighbour's second thread competes with the predictor for its core. Cases, each in fresh processes, round-robin:

- ``alone``: the predictor with nothing beside it (the baseline),
- ``beside a neighbour, BLAS default``: OpenBLAS with its default threads (what the nodes had before),
- ``beside a neighbour, BLAS limited``: the neighbour after ``core.thread_pools.limit_thread_pools(1)`` (the nodes
  now).

Prints each case's prediction p50 [ms] and its ratio to ``alone``, the neighbour's CPU per wall second, and the CPU.

    python bench/bench_blas_threads.py [BAG] [--calls 12] [--rounds 2] [--points 100000]

Without BAG a synthetic scene of 4 s is simulated first (about 15 s on 2 cores). This process imports neither
torch nor rclpy: the predictor and the neighbour are fresh interpreters started from it.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time

from child_scene import simulated_in_child

CASES = {"alone": None, "beside a neighbour, BLAS default": "default", "beside a neighbour, BLAS limited": "limited"}


def _predictor(args: argparse.Namespace) -> None:
    """Print the times [ms] of ``--calls`` predictions of the shipped CPU model on one torch thread, as JSON."""
    from selfsup_motion_ros.core.allocator import reuse_freed_memory

    reuse_freed_memory()  # as every node's process
    from selfsup_motion_ros.core.thread_pools import limit_thread_pools
    from selfsup_motion_ros.inference import InferenceSettings, MotionPredictor

    from scenes import SHIPPED, scene_samples

    limit_thread_pools(1)
    predictor = MotionPredictor.from_checkpoint(SHIPPED, settings=InferenceSettings(num_threads=1))
    samples = scene_samples(args.bag, predictor.config, count=args.calls)
    for sample in samples[:2]:  # warm-up
        predictor.predict(sample.frames, stamp_ns=0, frame_id="base_link")
    print("ready", flush=True)
    sys.stdin.readline()  # the neighbour is running
    times = []
    for i in range(args.calls):
        started = time.perf_counter()
        predictor.predict(samples[i % len(samples)].frames, stamp_ns=0, frame_id="base_link")
        times.append((time.perf_counter() - started) * 1e3)
    print(json.dumps(times), flush=True)


def _neighbour(args: argparse.Namespace) -> None:
    """Transform ``--points`` points again and again until stdin closes; print CPU seconds per wall second."""
    import os
    import threading

    import numpy as np

    from selfsup_motion_ros.core.geometry import transform_points

    if args.neighbour == "limited":
        from selfsup_motion_ros.core.thread_pools import limit_thread_pools

        limit_thread_pools(1)
    os.nice(10)
    points = np.random.default_rng(0).normal(0.0, 20.0, (args.points, 4)).astype(np.float32)
    pose = np.eye(4)
    closed = threading.Event()
    threading.Thread(target=lambda: (sys.stdin.read(), closed.set()), daemon=True).start()
    print("ready", flush=True)
    began, cpu = time.perf_counter(), time.process_time()
    while not closed.is_set():
        transform_points(pose, points)
    print(json.dumps((time.process_time() - cpu) / (time.perf_counter() - began)), flush=True)


def _run_case(args: argparse.Namespace, bag: str, neighbour: str | None) -> tuple[list[float], float | None]:
    common = [sys.executable, __file__, bag, "--calls", str(args.calls), "--points", str(args.points)]
    predictor = subprocess.Popen(common + ["--role", "predictor"], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                 text=True)
    assert predictor.stdout.readline().strip() == "ready"
    other = None
    if neighbour is not None:
        other = subprocess.Popen(common + ["--role", "neighbour", "--neighbour", neighbour], stdin=subprocess.PIPE,
                                 stdout=subprocess.PIPE, text=True)
        assert other.stdout.readline().strip() == "ready"
        time.sleep(0.5)  # its threads are started and busy
    out, _ = predictor.communicate("go\n", timeout=600)
    load = None
    if other is not None:
        load = json.loads(other.communicate("", timeout=60)[0].strip().splitlines()[-1])
    return json.loads(out.strip().splitlines()[-1]), load


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("bag", nargs="?", help="bag of real sweeps (default: a simulated scene)")
    parser.add_argument("--calls", type=int, default=12, help="timed predictions per case and round")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--points", type=int, default=100_000, help="points the neighbour transforms per call")
    parser.add_argument("--role", choices=("predictor", "neighbour"), help=argparse.SUPPRESS)
    parser.add_argument("--neighbour", choices=("default", "limited"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.role == "predictor":
        return _predictor(args)
    if args.role == "neighbour":
        return _neighbour(args)

    from selfsup_motion_ros.core.cpu import describe_cpu

    print(f"CPU: {describe_cpu()}; the predictor on one torch thread, the neighbour niced by 10")
    with tempfile.TemporaryDirectory() as tmp:
        bag = args.bag or simulated_in_child(tmp)
        times = {case: [] for case in CASES}
        loads = {case: [] for case in CASES}
        for _ in range(args.rounds):
            for case, neighbour in CASES.items():
                measured, load = _run_case(args, bag, neighbour)
                times[case] += measured
                if load is not None:
                    loads[case].append(load)
    baseline = statistics.median(times["alone"])
    for case in CASES:
        p50 = statistics.median(times[case])
        neighbour = f"  the neighbour used {statistics.mean(loads[case]):.2f} cores" if loads[case] else ""
        print(f"  {case:34s} p50 {p50:6.1f} ms  x{p50 / baseline:.2f} of alone{neighbour}")


if __name__ == "__main__":
    main()
