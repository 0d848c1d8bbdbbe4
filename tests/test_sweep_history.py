"""Sweep history: nearest sweep within a slop, input frames in the current ego frame, time jumps."""

from __future__ import annotations

import numpy as np
import pytest

from selfsup_motion_ros.core.geometry import se3
from selfsup_motion_ros.core.sweep_history import PosedSweep, SweepHistory, SweepOrderError
from selfsup_motion_ros.core.types import Sweep

S = 1_000_000_000


def _sweep(t_s: float) -> Sweep:
    return Sweep(stamp_ns=int(t_s * S), frame_id="lidar_top", points=np.array([[1.0, 0.0, 0.0, 5.0]], np.float32))


def test_input_frames_are_in_the_current_ego_frame():
    history = SweepHistory(capacity_s=2.0)
    lidar_on_base = se3(translation=[0.0, 0.0, 1.8])
    # The ego drives +x at 10 m/s; each sweep sees a point 1 m ahead of the LiDAR.
    for i in range(21):
        t = i * 0.05
        history.add(_sweep(t), se3(translation=[10.0 * t, 0.0, 0.0]) @ lidar_on_base)
    current = history.nearest(1 * S, slop_ns=0)
    frames = history.input_frames(current, offsets_s=(-1.0, -0.5, 0.0), T_map_base=se3(translation=[10.0, 0, 0]),
                                  slop_s=0.03)
    # A point seen 1 m ahead 1.0 s ago lies 10 m behind its current position: x = 1 - 10.
    np.testing.assert_allclose([f[0, 0] for f in frames], [-9.0, -4.0, 1.0], atol=1e-5)
    np.testing.assert_allclose([f[0, 2] for f in frames], [1.8, 1.8, 1.8], atol=1e-6)
    assert all(f[0, 3] == 5.0 and f.dtype == np.float32 for f in frames)


def test_missing_sweep_and_capacity():
    history = SweepHistory(capacity_s=0.6)
    for t in (0.0, 0.5, 1.0):
        history.add(_sweep(t), np.eye(4))
    assert len(history) == 2  # the sweep at 0 s fell out of the 0.6 s window
    current = history.nearest(1 * S, slop_ns=0)
    assert history.input_frames(current, offsets_s=(-1.0, -0.5, 0.0), T_map_base=np.eye(4), slop_s=0.05) is None
    assert history.nearest(int(0.52 * S), slop_ns=int(0.01 * S)) is None
    assert history.nearest(int(0.52 * S), slop_ns=int(0.05 * S)).sweep.stamp_ns == S // 2


def test_time_going_backwards_is_an_error():
    history = SweepHistory()
    history.add(_sweep(1.0), np.eye(4))
    with pytest.raises(SweepOrderError, match="older"):
        history.add(_sweep(0.5), np.eye(4))
    history.clear()
    history.add(_sweep(0.5), np.eye(4))
    assert isinstance(history.nearest(S // 2, slop_ns=0), PosedSweep)


def test_assembler_behind_a_pose_gate_poses_sweeps_and_survives_a_loop():
    """The predictor's pipeline: sweeps and /tf through a pose gate into the assembler; the gate's time jump clears
    the history, so frames of the second pass never use sweeps of the first."""
    from selfsup_motion_ros.core.pose_buffer import ExtrapolationError, StampedTransform
    from selfsup_motion_ros.core.pose_gate import PoseGate
    from selfsup_motion_ros.core.sweep_history import InputAssembler, SweepOrderError

    assembler = InputAssembler(offsets_s=(-0.5, 0.0), map_frame="map", base_frame="base_link", slop_s=0.03)
    released = []
    gate = PoseGate(assembler.poses, target_frame="map", source_frame="base_link",
                    release=lambda _, sweep: released.append(sweep), on_time_jump=assembler.time_jump)
    gate.add_transforms([StampedTransform("base_link", "lidar_top", 0, se3(translation=[0, 0, 2.0]))], static=True)

    def drive(t0: float) -> list:
        out = []
        for i in range(11):
            t = t0 + i * 0.05
            gate.add_transforms([StampedTransform("map", "base_link", int(t * S), se3(translation=[5.0 * t, 0, 0]))])
            gate.add("sweep", _sweep(t), int(t * S))
            gate.release()
            out += [assembler.frames(assembler.add_sweep(sweep)) for sweep in released]
            released.clear()
        return out

    frames = drive(10.0)
    assert all(f is None for f in frames[:10]) and frames[10] is not None
    np.testing.assert_allclose(frames[10][0][0, :3], [1.0 - 2.5, 0.0, 2.0], atol=1e-5)
    with pytest.raises(ExtrapolationError):
        assembler.add_sweep(_sweep(11.0))  # no pose yet for this stamp
    with pytest.raises(SweepOrderError, match="older than the newest"):
        assembler.add_sweep(_sweep(10.2))  # within the pass: out of order, not a jump
    frames = drive(0.0)  # the bag loops: time jumps back
    assert gate.time_jumps == 1 and len(frames) == 11 and frames[10] is not None and frames[9] is None