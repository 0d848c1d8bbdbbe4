"""The process's compute thread pools, set to one size: torch's intra-op threads, OpenCV's, and those of every BLAS
library loaded (numpy's, scipy's and OpenCV's own OpenBLAS builds).

OpenBLAS starts one thread per core and splits even a (N, 3) x (3, 3) product across them, so a node set to one
thread used more than one core whenever it moved points: a process transforming 100,000-point clouds used 1.39 of
2 cores, 1.00 with its pools limited (``bench/bench_blas_threads.py``). ``num_threads`` bounds every pool.
"""

from __future__ import annotations


def limit_thread_pools(threads: int) -> None:
    """Set torch's, OpenCV's and every loaded BLAS library's thread pool to ``threads`` (>= 1) for this process.
    BLAS libraries loaded later keep their own default."""
    limit_blas_threads(threads)
    import cv2
    import torch

    torch.set_num_threads(threads)
    cv2.setNumThreads(threads)


def limit_blas_threads(threads: int) -> None:
    """Set every loaded BLAS library's thread pool to ``threads`` (>= 1), importing neither torch nor OpenCV (the
    initialiser of the trainer's registration worker processes)."""
    if threads < 1:
        raise ValueError(f"threads must be >= 1, got {threads}")
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=threads, user_api="blas")  # in force from here on (not used as a context)
