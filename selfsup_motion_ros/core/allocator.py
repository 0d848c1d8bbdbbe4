"""glibc's allocator set to reuse freed memory in place, so that a prediction stops faulting in its tensors anew.

By default glibc gives every thread that allocates an arena of its own, maps each block above an adaptive threshold
(at most 32 MB) straight from the kernel, and hands the top of a heap back as soon as it is free. The network's
activations are freed and allocated again on every call, so each call faulted in fresh pages: about 3,800 per
prediction of the shipped CPU model in the main thread and 5,000 in a node's worker thread (where it took 1.44 x
the main thread's time), and 40,000 per training step on the whole grid. With one arena, blocks up to 32 MB taken
from the heap and freed memory kept (up to 1 GiB), a prediction faults in none and takes 0.85-0.90 x the main
thread's default time (``bench/bench_malloc_arena.py``). Training on 64-cell crops (the configs' default) allocates
small blocks and gains nothing measurable.
"""

from __future__ import annotations

import ctypes
import os
import sys

M_TRIM_THRESHOLD, M_MMAP_THRESHOLD, M_ARENA_MAX = -1, -3, -8  # glibc's malloc.h
MMAP_THRESHOLD_BYTES = 32 << 20  # the largest that glibc's adaptive threshold reaches on 64-bit
TRIM_THRESHOLD_BYTES = 1 << 30  # freed memory at a heap's top kept for reuse, up to this much
# glibc reads these at start: where the user set one, its allocator is theirs to tune.
USER_VARIABLES = ("MALLOC_ARENA_MAX", "MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_", "GLIBC_TUNABLES")


def reuse_freed_memory() -> bool:
    """Set glibc's malloc to one arena for every thread, a fixed 32 MB mmap threshold and a 1 GiB trim threshold.

    A thread that already allocated keeps its arena, so a process's ``main`` calls this before it starts threads
    (``rclpy.init`` starts the DDS threads, training its prefetch thread). Returns whether the settings are in force:
    False where the C library is not glibc or refuses, and where the user set one of ``USER_VARIABLES``.
    """
    if not sys.platform.startswith("linux") or any(v in os.environ for v in USER_VARIABLES):
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):  # no C library symbols, or one without mallopt (musl)
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    return all(mallopt(option, value) == 1 for option, value in (
        (M_ARENA_MAX, 1), (M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES), (M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES)))


def malloc_arena_count() -> int | None:
    """How many arenas glibc's allocator has made in this process (``malloc_info``'s heaps), or None where the C
    library cannot say."""
    try:
        libc = ctypes.CDLL(None)
        open_memstream, malloc_info, fclose, free = libc.open_memstream, libc.malloc_info, libc.fclose, libc.free
    except (OSError, AttributeError):
        return None
    buffer, size = ctypes.c_char_p(), ctypes.c_size_t()
    open_memstream.argtypes = (ctypes.POINTER(ctypes.c_char_p), ctypes.POINTER(ctypes.c_size_t))
    open_memstream.restype = ctypes.c_void_p
    malloc_info.argtypes, fclose.argtypes, free.argtypes = (ctypes.c_int, ctypes.c_void_p), (ctypes.c_void_p,), \
        (ctypes.c_void_p,)
    stream = open_memstream(ctypes.byref(buffer), ctypes.byref(size))
    if not stream:
        return None
    written = malloc_info(0, stream)
    fclose(stream)  # flushes: buffer and size hold the text from here
    try:
        return ctypes.string_at(buffer, size.value).decode().count("<heap nr=") if written == 0 else None
    finally:
        free(ctypes.cast(buffer, ctypes.c_void_p))
