"""One size for the process's compute thread pools (core/thread_pools.py), checked in a fresh interpreter: the
pools belong to the whole process."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from selfsup_motion_ros.core.thread_pools import limit_thread_pools

CHILD = r"""
import json
import cv2, numpy, scipy.linalg, torch
from threadpoolctl import threadpool_info
from selfsup_motion_ros.core.thread_pools import limit_thread_pools

blas = lambda: sorted(p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas")
before = blas()
limit_thread_pools(1)
print(json.dumps({"before": before, "after": blas(), "torch": torch.get_num_threads(), "cv2": cv2.getNumThreads()}))
"""


def test_every_blas_library_torch_and_opencv_get_the_size():
    environ = {k: v for k, v in os.environ.items()
               if k not in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
    out = subprocess.run([sys.executable, "-c", CHILD], env=environ, capture_output=True, text=True, timeout=120,
                         check=True).stdout
    pools = json.loads(out.strip().splitlines()[-1])
    assert len(pools["before"]) >= 2  # numpy's and scipy's OpenBLAS at least
    if (os.cpu_count() or 1) > 1:
        assert max(pools["before"]) > 1  # by default OpenBLAS takes every core: the limit has work to do
    assert pools["after"] == [1] * len(pools["before"])
    assert pools["torch"] == 1 and pools["cv2"] == 1


@pytest.mark.parametrize("threads", [0, -2])
def test_a_size_below_one_is_refused(threads):
    with pytest.raises(ValueError, match=f"got {threads}"):
        limit_thread_pools(threads)
