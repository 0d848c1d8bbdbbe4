"""The process's compute thread pools, set to one size: torch's intra-op threads, OpenCV's, and those of every BLAS
library loaded (numpy's, scipy's and OpenCV's own OpenBLAS builds).

OpenBLAS starts one thread per core and splits even a (N, 3) x (3, 3) product across them: a 100,000-point
transform kept both of 2 cores busy (1.6-1.9 x its wall time in CPU), so a labeler or trainer limited to one torch
thread still took the core the predictor runs on whenever it moved points.
"""

from __future__ import annotations


def limit_thread_pools(threads: int) -> None:
    """Set torch's, OpenCV's and every loaded BLAS library's thread pool to ``threads`` (>= 1) for this process.
    BLAS libraries loaded later keep their own default."""
    if threads < 1:
        raise ValueError(f"threads must be >= 1, got {threads}")
    import cv2
    import torch
    from threadpoolctl import threadpool_limits

    torch.set_num_threads(threads)
    cv2.setNumThreads(threads)
    threadpool_limits(limits=threads, user_api="blas")  # in force from here on (not used as a context)
