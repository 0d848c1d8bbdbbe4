"""Model benchmarks: full-size inference paths and small-config training steps, on CPU.

Inference: the paper's model (pillars, 3 sweeps, 256 x 256, width 1) and the shipped CPU model's size
(config/cpu_small.yaml: 128 x 128 cells of 0.5 m, width 0.25, motion-state head) on ``--threads`` cores; eager fp32
against the paths of ``model.export.prepare_for_inference`` (BN folding, channels-last, bf16 autocast where the CPU
has native bf16, torch.compile with ``--compile``) and the exported graph in ONNX Runtime (``model.onnx_export``),
timed round-robin so every path sees the same machine load. Prints p50 / p95 latency, the speed-up over eager and the
max abs displacement difference from eager [m]. Targets: full model p50 <= 150 ms, CPU model p50 <= 40 ms.

Training: forward + self-supervised loss + backward + AdamW step of a small config per batch size, each batch size in
a fresh process so that its peak RSS (resource.getrusage) is its own. Prints step time, time per window relative to
batch 1, and peak memory.

    python bench/bench_model.py [--repeats 10] [--threads 2] [--compile] [--train-batches 1 2 4] [--skip-train]
"""

from __future__ import annotations

import argparse
import multiprocessing
import resource
import statistics
import time

import numpy as np
import torch

from selfsup_motion_ros.config import load_config
from selfsup_motion_ros.core.bev import GridConfig
from selfsup_motion_ros.core.cpu import describe_cpu, has_native_bf16
from selfsup_motion_ros.model.builder import build_model, pillar_motionnet
from selfsup_motion_ros.model.config import LossConfig
from selfsup_motion_ros.model.export import prepare_for_inference
from selfsup_motion_ros.model.inputs import pack_sweeps
from selfsup_motion_ros.model.losses import SelfSupervisedLoss
from selfsup_motion_ros.model.onnx_export import OnnxRuntimeModel
from selfsup_motion_ros.labels.window import LabelledWindow
from selfsup_motion_ros.training.batches import collate_windows

POINTS_PER_SWEEP = 30000


def lidar_like_sweep(rng: np.random.Generator, n: int, extent: float) -> np.ndarray:
    """(n, 4) points dense near the sensor and sparse far away, like a spinning LiDAR."""
    r = np.minimum(rng.exponential(extent / 3, n) + 1.0, extent * 1.4)
    a = rng.uniform(0, 2 * np.pi, n)
    return np.c_[r * np.cos(a), r * np.sin(a), rng.uniform(-2.5, 1.5, n), rng.uniform(0, 1, n)].astype(np.float32)


def _randomise_batchnorm(model: torch.nn.Module) -> None:
    """Non-trivial BN statistics, as after training, so folding is measured on real arithmetic."""
    gen = torch.Generator().manual_seed(0)
    for m in model.modules():
        if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
            m.running_mean.copy_(torch.randn(m.num_features, generator=gen) * 0.1)
            m.running_var.copy_(torch.rand(m.num_features, generator=gen) + 0.5)


def _percentile(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q))


def bench_inference(args: argparse.Namespace) -> None:
    torch.manual_seed(0)
    full = pillar_motionnet(grid=GridConfig()).eval()
    cpu_config = load_config("config/cpu_small.yaml")
    cpu_small = build_model(cpu_config.model, cpu_config.grid).eval()
    for name, model, extent in (("full model, 256x256 cells of 0.25 m, width 1", full, 32.0),
                                ("CPU model (config/cpu_small.yaml), 128x128 cells of 0.5 m, width 0.25", cpu_small,
                                 32.0)):
        _randomise_batchnorm(model)
        bench_one_model(args, name, model, extent)


def bench_one_model(args: argparse.Namespace, title: str, model: torch.nn.Module, extent: float) -> None:
    rng = np.random.default_rng(0)
    points, frame_index = pack_sweeps([[lidar_like_sweep(rng, POINTS_PER_SWEEP, extent) for _ in range(3)]])
    if model.has_state_head:  # an untrained state head may shut every cell; centre it so errors are measured
        with torch.no_grad():
            model.net.state_head.out.bias -= model(points, frame_index, 1, with_state=True)[1].median()

    def eager(p, f, b):
        with torch.inference_mode():
            return model(p, f, b)

    paths = {"eager fp32": eager,
             "fold-bn fp32": prepare_for_inference(model, fold_bn=True),
             "fold-bn + channels-last fp32": prepare_for_inference(model, fold_bn=True, channels_last=True),
             "onnxruntime fp32": OnnxRuntimeModel(model, num_threads=args.threads)}
    if has_native_bf16() or args.force_bf16:
        paths["fold-bn + bf16 autocast"] = prepare_for_inference(model, dtype=torch.bfloat16)
    else:
        print(f"bf16 autocast skipped: {describe_cpu()} has no native bf16 (AMX / AVX512-BF16); "
              "emulated bf16 convs take minutes here (--force-bf16 to run anyway)")
    if args.compile:
        paths["fold-bn + torch.compile"] = prepare_for_inference(model, fold_bn=True, compile=True)

    reference = eager(points, frame_index, 1)
    errors, times = {}, {name: [] for name in paths}
    for name, fn in paths.items():  # warm-up (and compilation)
        start = time.perf_counter()
        errors[name] = (fn(points, frame_index, 1) - reference).abs().max().item()
        print(f"warm-up {name}: {time.perf_counter() - start:.2f} s")
    for _ in range(args.repeats):
        for name, fn in paths.items():
            start = time.perf_counter()
            fn(points, frame_index, 1)
            times[name].append(time.perf_counter() - start)
    with torch.inference_mode():
        enc_times = []
        for _ in range(args.repeats):
            start = time.perf_counter()
            model.encoder(points, frame_index, 1)
            enc_times.append(time.perf_counter() - start)
    base = statistics.median(times["eager fp32"])
    print(f"\ninference, {title}: 3 sweeps x {POINTS_PER_SWEEP} points, {args.threads} threads, "
          f"{args.repeats} repeats, CPU {describe_cpu()}")
    # min is shown beside p50 / p95 because the cores are shared: it is the least disturbed run.
    print(f"{'path':32s} {'p50 ms':>9s} {'p95 ms':>9s} {'min ms':>9s} {'speed-up':>9s} {'max|err| m':>11s}")
    for name in paths:
        p50 = statistics.median(times[name])
        print(f"{name:32s} {p50 * 1e3:9.1f} {_percentile(times[name], 95) * 1e3:9.1f} {min(times[name]) * 1e3:9.1f} "
              f"{base / p50:8.2f}x {errors[name]:11.2e}")
    print(f"{'  of which pillar encoder':32s} {statistics.median(enc_times) * 1e3:9.1f} {'':9s} "
          f"{min(enc_times) * 1e3:9.1f}")


def _box_window(rng: np.random.Generator, extent: float) -> tuple[list[np.ndarray], LabelledWindow]:
    """Input sweeps (t-1.0, t-0.5, t) and loss frames of a scene with one moving box over static points."""
    background = lidar_like_sweep(rng, 8000, extent)
    box = np.c_[rng.uniform(2, 5, (400, 2)), rng.uniform(-1, 0.5, (400, 1)), rng.uniform(0, 1, (400, 1))]
    frames = {}
    for t in (-2, -1, 0, 1, 2):
        moved = box.copy()
        moved[:, :2] += np.array([0.6, 0.2]) * t
        frames[t] = np.concatenate([moved, background]).astype(np.float32)
    dynamic = np.r_[np.ones(len(box), bool), np.zeros(len(background), bool)]
    pieces = np.r_[np.zeros(len(box), np.int64), np.full(len(background), -1)]
    window = LabelledWindow.from_steps({t: (frames[t], dynamic) for t in (-1, 0, 1, 2)}, pieces=pieces)
    return [frames[-2], frames[-1], frames[0]], window


def _train_steps(batch_size: int, threads: int, steps: int, queue: multiprocessing.Queue) -> None:
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    start_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # the imports alone
    grid = GridConfig(x_range=(-16.0, 16.0), y_range=(-16.0, 16.0))
    model = pillar_motionnet(grid=grid, pillar_channels=16, width_mult=0.25)
    loss_fn = SelfSupervisedLoss(LossConfig(), horizons_s=model.horizons_s)
    optimiser = torch.optim.AdamW(model.parameters(), lr=0.008, weight_decay=0.01)
    rng = np.random.default_rng(batch_size)
    scenes = [_box_window(rng, 16.0) for _ in range(batch_size)]
    points, frame_index = pack_sweeps([s[0] for s in scenes])
    loss_batch = collate_windows([s[1] for s in scenes], frames=(1, 2, -1), grid=grid, ego_box=(-1.5, 2.5, -0.8, 0.8))
    times = []
    for _ in range(steps + 1):
        start = time.perf_counter()
        total = loss_fn(model(points, frame_index, batch_size), loss_batch)["total"]
        optimiser.zero_grad()
        total.backward()
        optimiser.step()
        times.append(time.perf_counter() - start)
    peak_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    queue.put((statistics.median(times[1:]), peak_mib, peak_mib - start_mib))


def bench_training(args: argparse.Namespace) -> None:
    print(f"\ntraining step, small config (pillars 16 ch, width 0.25, 128x128 cells, ~8.4k points per sweep), "
          f"{args.threads} threads")
    print(f"{'batch':>5s} {'step ms':>9s} {'ms / window':>12s} {'vs batch 1':>11s} {'peak RSS MiB':>13s} "
          f"{'over imports':>13s}")
    ctx = multiprocessing.get_context("spawn")
    per_window_1 = None
    for batch_size in args.train_batches:
        queue = ctx.Queue()
        proc = ctx.Process(target=_train_steps, args=(batch_size, args.threads, args.train_steps, queue))
        proc.start()
        step, peak, growth = queue.get()
        proc.join()
        per_window = step / batch_size
        per_window_1 = per_window_1 or per_window
        print(f"{batch_size:5d} {step * 1e3:9.1f} {per_window * 1e3:12.1f} {per_window_1 / per_window:10.2f}x "
              f"{peak:13.0f} {growth:13.0f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--compile", action="store_true", help="also time torch.compile (slow to compile)")
    parser.add_argument("--force-bf16", action="store_true", help="time bf16 autocast even without native bf16")
    parser.add_argument("--train-batches", type=int, nargs="+", default=[1, 2, 4])
    parser.add_argument("--train-steps", type=int, default=5)
    parser.add_argument("--skip-train", action="store_true")
    parser.add_argument("--skip-inference", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    if not args.skip_inference:
        bench_inference(args)
    if not args.skip_train:
        bench_training(args)


if __name__ == "__main__":
    main()
