"""glibc's malloc set to reuse freed memory (core/allocator.py), checked in fresh interpreters: the settings must
precede the process's threads."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from selfsup_motion_ros.core.allocator import USER_VARIABLES

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's allocator")

CHILD = r"""
import json, resource, sys, threading
import numpy as np
from selfsup_motion_ros.core.allocator import malloc_arena_count, reuse_freed_memory

applied = reuse_freed_memory() if sys.argv[1] == "reuse" else None
turn, done = threading.Lock(), threading.Barrier(3)
faults = [[] for _ in range(3)]

def work(k):
    for _ in range(4):  # a 16 MB block taken and freed, as a network's activations are on every call
        with turn:  # one thread at a time, all of them alive (a live thread keeps its arena)
            before = resource.getrusage(resource.RUSAGE_THREAD).ru_minflt
            block = np.ones(2 << 20)  # writes every page
            faults[k].append(resource.getrusage(resource.RUSAGE_THREAD).ru_minflt - before)
            del block
    done.wait()

threads = [threading.Thread(target=work, args=(k,)) for k in range(3)]
for t in threads:
    t.start()
for t in threads:
    t.join()
print(json.dumps({"applied": applied, "arenas": malloc_arena_count(), "faults": faults}))
"""


def _child(mode: str, **env) -> dict:
    environ = {k: v for k, v in os.environ.items() if k not in USER_VARIABLES}
    out = subprocess.run([sys.executable, "-c", CHILD, mode], env={**environ, **env}, capture_output=True,
                         text=True, timeout=120, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def test_freed_blocks_are_reused_in_place_by_every_thread_from_one_arena():
    """Three live threads in turn each take and free a 16 MB block four times: only the process's first block
    faults its pages in; every later one, in every thread, reuses them."""
    reused = _child("reuse")
    assert reused["applied"] is True
    assert reused["arenas"] == 1
    blocks = sorted((f for thread in reused["faults"] for f in thread), reverse=True)
    assert blocks[0] > 100  # new memory (huge pages, where the kernel gives them, fault in fewer)
    assert sum(blocks[1:]) < blocks[0] / 10, reused["faults"]


def test_glibc_defaults_fault_each_threads_blocks_in_anew():
    """The check above can fail: by default each live thread allocates from an arena of its own and faults its
    own first blocks in (the counts are the allocator's, not constants)."""
    default = _child("default")
    assert default["applied"] is None
    assert default["arenas"] > 1
    first = max(default["faults"][0])
    assert all(max(thread) > first / 2 for thread in default["faults"]), default["faults"]


def test_a_setting_the_user_made_is_left_alone():
    assert _child("reuse", MALLOC_ARENA_MAX="2")["applied"] is False
