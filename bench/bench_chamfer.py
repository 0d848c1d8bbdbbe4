"""Chamfer loss + gradient: KD-tree indices + differentiable gather vs dense torch.cdist autograd.

Both compute the paper's symmetric squared Chamfer distance (mean per direction) of two point sets and its gradient
with respect to both. The dense baseline runs cdist in row blocks under activation checkpointing so that its memory
stays bounded (the full 20k x 20k matrix and its autograd buffers would take several GB); it is still the dense
O(N M) computation. Prints p50 times, the ratio and the loss / gradient agreement. Then the nearest-neighbour search
of both directions alone, unclipped and stopping at the CPU config's 2 m clip: pykdtree (the losses' Euclidean
search) against scipy's cKDTree (the search before it).

    python bench/bench_chamfer.py [--points 20000] [--repeats 5] [--dense-repeats 1] [--threads 2]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch
from torch.utils.checkpoint import checkpoint

from selfsup_motion_ros.core.cpu import describe_cpu
from selfsup_motion_ros.model import neighbours
from selfsup_motion_ros.model.losses import chamfer_distance

BLOCK_ROWS = 2048


def _block_min(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return (torch.cdist(a, b) ** 2).min(dim=1).values


def _directed_dense(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Mean over a of the squared distance to the nearest b, by dense cdist in checkpointed row blocks."""
    parts = [checkpoint(_block_min, a[i:i + BLOCK_ROWS], b, use_reentrant=False) for i in range(0, len(a), BLOCK_ROWS)]
    return torch.cat(parts).mean()


def dense_chamfer(source: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    return _directed_dense(source, target) + _directed_dense(target, source)


def _timed(fn, source: torch.Tensor, target: torch.Tensor) -> tuple[float, torch.Tensor, torch.Tensor, torch.Tensor]:
    source.grad, target.grad = None, None
    start = time.perf_counter()
    loss = fn(source, target)
    loss.backward()
    return time.perf_counter() - start, loss.detach(), source.grad.clone(), target.grad.clone()


def _search_times(a: np.ndarray, b: np.ndarray, *, bound: float, repeats: int) -> dict[str, float]:
    """Median seconds of both directions' nearest-neighbour search (tree building included) per library."""
    searches = {"scipy cKDTree": neighbours._search_ckdtree, "pykdtree": neighbours._search_pykdtree}
    times: dict[str, list[float]] = {name: [] for name in searches}
    for _ in range(repeats):  # alternated, so both see the same load
        for name, search in searches.items():
            start = time.perf_counter()
            for x, y in ((a, b), (b, a)):
                search(y, x, k=1, p=2.0, max_distance=bound)
            times[name].append(time.perf_counter() - start)
    return {name: statistics.median(values) for name, values in times.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=20000, help="points in each of the two sets")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--dense-repeats", type=int, default=1, help="the dense baseline takes tens of seconds")
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    gen = torch.Generator().manual_seed(0)
    # A LiDAR-like spread: 64 m square, 5 m high; the target is the source moved and jittered.
    source = (torch.rand(args.points, 3, generator=gen) * torch.tensor([64.0, 64.0, 5.0]) - 32).requires_grad_()
    target = (source.detach() + torch.randn(args.points, 3, generator=gen) * 0.2 + 0.3).requires_grad_()

    # KD-tree runs first: after the dense run torch's idle OpenMP threads keep spinning and would slow scipy down.
    kd_runs = [_timed(chamfer_distance, source, target) for _ in range(args.repeats)]
    dense_runs = [_timed(dense_chamfer, source, target) for _ in range(args.dense_repeats)]
    kd_times, dense_times = [r[0] for r in kd_runs], [r[0] for r in dense_runs]
    _, loss_kd, gs_kd, gt_kd = kd_runs[-1]
    _, loss_dense, gs_dense, gt_dense = dense_runs[-1]
    kd, dense = statistics.median(kd_times), statistics.median(dense_times)
    print(f"CPU: {describe_cpu()}; points: 2 x {args.points}, threads: {args.threads}, repeats: kd {args.repeats}, "
          f"dense {args.dense_repeats}")
    print(f"kd-tree + gather  p50 {kd * 1e3:8.1f} ms  min {min(kd_times) * 1e3:8.1f} ms  "
          "(forward + backward; target <= 100 ms)")
    print(f"dense cdist       p50 {dense * 1e3:8.1f} ms")
    print(f"speed-up (dense / kd-tree): {dense / kd:.1f}x")
    print(f"loss: kd {loss_kd.item():.6f}  dense {loss_dense.item():.6f}  "
          f"|diff| {abs(loss_kd - loss_dense).item():.2e}")
    print(f"max |grad diff|: source {(gs_kd - gs_dense).abs().max().item():.2e}  "
          f"target {(gt_kd - gt_dense).abs().max().item():.2e}")
    a, b = source.detach().double().numpy(), target.detach().double().numpy()
    for bound in (float("inf"), 2.0):
        times = _search_times(a, b, bound=bound, repeats=args.repeats)
        base = times["scipy cKDTree"]
        print(f"search, both directions, {'unclipped' if np.isinf(bound) else f'stopping at {bound:g} m'}: "
              + ", ".join(f"{name} {t * 1e3:.1f} ms (x{base / t:.2f})" for name, t in times.items()))


if __name__ == "__main__":
    main()
