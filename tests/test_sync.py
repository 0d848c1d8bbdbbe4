"""Stamp synchronisation: nearest within slop, ties, missing streams, bounded buffers, sweep/frame pairing."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from selfsup_motion_ros.core.sync import StampSync, match_nearest, pair_sweeps_with_frames

MS = 1_000_000  # ns per millisecond


@dataclass
class Msg:
    stamp_ns: int
    name: str


def test_match_nearest_slop_and_ties():
    stamps = np.array([0, 100, 200]) * MS
    query = np.array([-30, 40, 50, 60, 260, 199, 500]) * MS
    # 50 ms is equidistant from 0 and 100 -> the earlier one; 260 ms and 500 ms are past the 50 ms slop.
    np.testing.assert_array_equal(match_nearest(query, stamps, slop_ns=50 * MS), [0, 0, 0, 1, -1, 2, -1])
    np.testing.assert_array_equal(match_nearest(query, stamps, slop_ns=0), [-1, -1, -1, -1, -1, -1, -1])
    np.testing.assert_array_equal(match_nearest(np.array([100 * MS]), stamps, slop_ns=0), [1])


def test_match_nearest_bad_and_empty_input():
    np.testing.assert_array_equal(match_nearest(np.array([1, 2]), np.array([], dtype=np.int64), slop_ns=10), [-1, -1])
    with pytest.raises(ValueError, match="sorted"):
        match_nearest(np.array([1]), np.array([5, 3]), slop_ns=10)
    with pytest.raises(ValueError, match="slop_ns must be >= 0, got -1"):
        match_nearest(np.array([1]), np.array([1]), slop_ns=-1)


def test_pair_sweeps_with_frames_20hz_lidar_12hz_cameras():
    sweeps = [Msg(k * 50 * MS, f"sweep{k}") for k in range(5)]  # 0, 50, ..., 200 ms
    front = [Msg(round(k * 83.333 * MS) + 5 * MS, f"front{k}") for k in (2, 0, 1)]  # 5, 88, 172 ms; unsorted
    back = [Msg(400 * MS, "back0")]
    pairs = pair_sweeps_with_frames(sweeps, {"cam_front": front, "cam_back": back}, slop_ns=30 * MS)
    # Sweep 50 ms: nearest frames at 5 and 88.3 ms are 45 and 38.3 ms away, both past the 30 ms slop.
    assert [p["cam_front"].name if p["cam_front"] else None for p in pairs] == [
        "front0", None, "front1", "front2", "front2"]
    assert all(p["cam_back"] is None for p in pairs)


def test_stamp_sync_nearest_and_missing_streams():
    sync = StampSync(["lidar_top", "cam_front", "cam_back"], capacity=4)
    for k, stamp in enumerate([0, 83, 166]):
        sync.add("cam_front", stamp * MS, f"front{k}")
    assert sync.nearest("cam_front", 100 * MS, slop_ns=25 * MS) == (83 * MS, "front1")
    # 124.5 ms is equidistant from 83 and 166 -> the earlier one.
    assert sync.nearest("cam_front", 124_500_000, slop_ns=50 * MS) == (83 * MS, "front1")
    assert sync.nearest("cam_front", 300 * MS, slop_ns=50 * MS) is None
    assert sync.match(90 * MS, streams=["cam_front", "cam_back"], slop_ns=20 * MS) == {
        "cam_front": (83 * MS, "front1"), "cam_back": None}
    with pytest.raises(ValueError, match="unknown stream 'cam_frnt'"):
        sync.add("cam_frnt", 0, "x")
    with pytest.raises(ValueError, match="unknown stream 'radar'"):
        sync.nearest("radar", 0, slop_ns=1)


def test_stamp_sync_bounded_out_of_order_and_clear():
    sync = StampSync(["cam"], capacity=3)
    for stamp in (10, 30, 20, 40):  # 20 arrives late; capacity drops the oldest stamp (10)
        sync.add("cam", stamp * MS, stamp)
    assert sync.nearest("cam", 10 * MS, slop_ns=5 * MS) is None
    assert sync.nearest("cam", 21 * MS, slop_ns=5 * MS) == (20 * MS, 20)
    sync.clear()
    assert sync.nearest("cam", 40 * MS, slop_ns=5 * MS) is None
    with pytest.raises(ValueError, match="capacity"):
        StampSync(["cam"], capacity=0)
    with pytest.raises(ValueError, match="at least one stream"):
        StampSync([])
