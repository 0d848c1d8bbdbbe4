"""Stamp synchronisation of sensor streams that are not aligned (LiDAR at 20 Hz, cameras at 12 Hz).

Rules shared by everything here:

- nearest: the message whose stamp is closest to the query stamp, accepted only if ``|stamp - query| <= slop_ns``;
- ties: when an earlier and a later message are equally close, the earlier one wins (it has already been received,
  and the choice is deterministic);
- missing: a stream with nothing within the slop gives ``None`` (``-1`` for index matching), never a farther message;
  the caller decides whether to skip the sweep or go on without that camera.
"""

from __future__ import annotations

import bisect
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np


def _check_slop(slop_ns: int) -> int:
    if slop_ns < 0:
        raise ValueError(f"slop_ns must be >= 0, got {slop_ns}")
    return int(slop_ns)


def match_nearest(query_stamps: np.ndarray, stamps: np.ndarray, *, slop_ns: int) -> np.ndarray:
    """For each query stamp, the index of the nearest of ``stamps`` within the slop.

    Args:
        query_stamps: (M,) int64 stamps [ns] to match (e.g. LiDAR sweeps).
        stamps: (N,) int64 stamps [ns] sorted ascending (e.g. one camera's frames).
        slop_ns: largest accepted |stamp - query| [ns].

    Returns:
        (M,) int64 indices into ``stamps``; -1 where no stamp is within the slop. Ties go to the earlier stamp.

    Raises:
        ValueError: if ``stamps`` is not sorted or ``slop_ns`` is negative.
    """
    slop_ns = _check_slop(slop_ns)
    query = np.asarray(query_stamps, dtype=np.int64).reshape(-1)
    ref = np.asarray(stamps, dtype=np.int64).reshape(-1)
    if len(ref) and np.any(np.diff(ref) < 0):
        raise ValueError(f"stamps must be sorted ascending, got {ref.tolist()[:10]}...")
    if not len(ref):
        return np.full(len(query), -1, dtype=np.int64)
    after = np.clip(np.searchsorted(ref, query, side="left"), 0, len(ref) - 1)
    before = np.clip(after - 1, 0, len(ref) - 1)
    pick_before = np.abs(query - ref[before]) <= np.abs(ref[after] - query)
    best = np.where(pick_before, before, after)
    return np.where(np.abs(ref[best] - query) <= slop_ns, best, -1)


def pair_sweeps_with_frames(sweeps: Sequence[Any], frames_by_camera: Mapping[str, Sequence[Any]], *,
                            slop_ns: int) -> list[dict[str, Any | None]]:
    """Pair each sweep with the nearest frame of each camera (offline, e.g. a whole bag).

    Args:
        sweeps: objects with ``stamp_ns`` (e.g. core ``Sweep``), any order.
        frames_by_camera: camera name -> objects with ``stamp_ns`` (e.g. ``CameraFrame``), any order.
        slop_ns: largest accepted |frame stamp - sweep stamp| [ns].

    Returns:
        One dict per sweep, in the order of ``sweeps``: camera name -> nearest frame, or None when that camera has
        no frame within the slop (ties go to the earlier frame).
    """
    sweep_stamps = np.array([s.stamp_ns for s in sweeps], dtype=np.int64)
    pairs: list[dict[str, Any | None]] = [{} for _ in sweeps]
    for camera, frames in frames_by_camera.items():
        order = sorted(range(len(frames)), key=lambda k: frames[k].stamp_ns)
        stamps = np.array([frames[k].stamp_ns for k in order], dtype=np.int64)
        for pair, idx in zip(pairs, match_nearest(sweep_stamps, stamps, slop_ns=slop_ns)):
            pair[camera] = frames[order[idx]] if idx >= 0 else None
    return pairs


class StampSync:
    """Bounded, stamp-sorted buffers of recent messages per stream, answering nearest-stamp queries (live use).

    Args:
        streams: names of the streams (e.g. ``("lidar_top", "cam_front", ...)``); others are rejected, so a typo is
            an error rather than a stream that never matches.
        capacity: messages kept per stream; the oldest stamps are dropped first.
    """

    def __init__(self, streams: Iterable[str], *, capacity: int = 32) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self._capacity = capacity
        self._stamps: dict[str, list[int]] = {s: [] for s in streams}
        self._items: dict[str, list[Any]] = {s: [] for s in self._stamps}
        if not self._stamps:
            raise ValueError("StampSync needs at least one stream")

    def _stream(self, stream: str) -> list[int]:
        if stream not in self._stamps:
            raise ValueError(f"unknown stream {stream!r} (streams: {sorted(self._stamps)})")
        return self._stamps[stream]

    def add(self, stream: str, stamp_ns: int, item: Any) -> None:
        """Buffer ``item`` at ``stamp_ns``; a late (out-of-order) message is inserted in stamp order, after any
        message with the same stamp."""
        stamps, items = self._stream(stream), self._items[stream]
        i = bisect.bisect_right(stamps, int(stamp_ns))
        stamps.insert(i, int(stamp_ns))
        items.insert(i, item)
        if len(stamps) > self._capacity:
            del stamps[0], items[0]

    def nearest(self, stream: str, stamp_ns: int, *, slop_ns: int) -> tuple[int, Any] | None:
        """(stamp, item) of the buffered message nearest ``stamp_ns`` within the slop, else None (also for an empty
        stream). Ties go to the earlier message."""
        stamps = self._stream(stream)
        idx = int(match_nearest(np.array([stamp_ns]), np.array(stamps, dtype=np.int64), slop_ns=slop_ns)[0])
        return (stamps[idx], self._items[stream][idx]) if idx >= 0 else None

    def match(self, stamp_ns: int, *, streams: Iterable[str], slop_ns: int) -> dict[str, tuple[int, Any] | None]:
        """``nearest`` for several streams at once: stream -> (stamp, item) or None."""
        return {s: self.nearest(s, stamp_ns, slop_ns=slop_ns) for s in streams}

    def clear(self) -> None:
        """Empty every stream (e.g. after time jumped back in a looping bag)."""
        for stream in self._stamps:
            self._stamps[stream].clear()
            self._items[stream].clear()
