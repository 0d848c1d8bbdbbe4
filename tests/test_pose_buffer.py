"""PoseBuffer: interpolation against hand-computed poses, static chains, extrapolation, pruning, time jumps."""

from __future__ import annotations

import math

import numpy as np
import pytest

from selfsup_motion_ros.core.geometry import invert_se3, se3, yaw_to_rotation
from selfsup_motion_ros.core.pose_buffer import (
    ConnectivityError,
    ExtrapolationError,
    PoseBuffer,
    StampedTransform,
    TimeJumpError,
)

pytestmark = pytest.mark.timeout(60)

S = 1_000_000_000  # ns per second


def pose(yaw_deg: float, x: float, y: float = 0.0, z: float = 0.0) -> np.ndarray:
    return se3(yaw_to_rotation(math.radians(yaw_deg)), [x, y, z])


@pytest.fixture
def buffer() -> PoseBuffer:
    buf = PoseBuffer(history_s=10.0)
    buf.add("map", "base_link", 1 * S, pose(0, 0.0))
    buf.add("map", "base_link", 2 * S, pose(90, 10.0, 4.0))
    buf.add_static("base_link", "cam_front", se3(None, [1.5, 0.0, 1.6]))
    buf.add_static("base_link", "lidar_top", pose(180, 0.0, 0.0, 1.8))
    return buf


def test_halfway_is_yaw_45_and_translation_midpoint(buffer):
    np.testing.assert_allclose(buffer.lookup("map", "base_link", 1_500_000_000), pose(45, 5.0, 2.0), atol=1e-12)


def test_quarter_way_and_exact_hits(buffer):
    np.testing.assert_allclose(buffer.lookup("map", "base_link", 1_250_000_000), pose(22.5, 2.5, 1.0), atol=1e-12)
    np.testing.assert_array_equal(buffer.lookup("map", "base_link", 2 * S), pose(90, 10.0, 4.0))
    np.testing.assert_array_equal(buffer.lookup("map", "base_link", 1 * S), pose(0, 0.0))


def test_slerp_takes_short_way_across_180():
    buf = PoseBuffer()
    buf.add("map", "base_link", 0, pose(170, 0.0))
    buf.add("map", "base_link", 2 * S, pose(-170, 0.0))
    np.testing.assert_allclose(buf.lookup("map", "base_link", S), pose(180, 0.0), atol=1e-12)


def test_slerp_about_a_tilted_axis_halfway():
    # 0 -> 120 deg about (1, 1, 1) / sqrt(3) (x -> y -> z -> x); halfway is 60 deg about the same axis, by Rodrigues
    # cos(60) I + sin(60) [n]x + (1 - cos(60)) n n^T.
    buf = PoseBuffer()
    buf.add("map", "base_link", 0, np.eye(4))
    buf.add("map", "base_link", 2 * S, se3(np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]), [3, 0, 0]))
    expected = np.array([[2.0, -1.0, 2.0], [2.0, 2.0, -1.0], [-1.0, 2.0, 2.0]]) / 3.0
    np.testing.assert_allclose(buf.lookup("map", "base_link", S), se3(expected, [1.5, 0, 0]), atol=1e-12)


def test_slerp_of_nearly_equal_rotations_is_finite():
    buf = PoseBuffer()
    buf.add("map", "base_link", 0, pose(30.0, 0.0))
    buf.add("map", "base_link", S, pose(30.0 + 1e-9, 1.0))
    T = buf.lookup("map", "base_link", S // 2)
    assert np.isfinite(T).all()
    np.testing.assert_allclose(T, pose(30.0, 0.5), atol=1e-12)


def test_chain_through_static_and_inverse(buffer):
    # map -> cam_front at t=2 s: base at (10, 4) yawed 90 deg; camera 1.5 m ahead of base -> (10, 5.5, 1.6).
    T_map_cam = buffer.lookup("map", "cam_front", 2 * S)
    np.testing.assert_allclose(T_map_cam, pose(90, 10.0, 5.5, 1.6), atol=1e-12)
    np.testing.assert_allclose(buffer.lookup("cam_front", "map", 2 * S), invert_se3(T_map_cam), atol=1e-12)
    # Sibling frames meet at base_link: any stamp works, only static edges are involved.
    T_cam_lidar = buffer.lookup("cam_front", "lidar_top", 123)
    np.testing.assert_allclose(T_cam_lidar, invert_se3(se3(None, [1.5, 0, 1.6])) @ pose(180, 0, 0, 1.8), atol=1e-12)
    np.testing.assert_array_equal(buffer.lookup("map", "map", 0), np.eye(4))


def test_extrapolation_error_names_range(buffer):
    with pytest.raises(ExtrapolationError, match=r"map -> base_link at 2000000001 ns .* \[1000000000, 2000000000\]"):
        buffer.lookup("map", "cam_front", 2 * S + 1)
    with pytest.raises(ValueError):  # the dedicated errors are ValueErrors
        buffer.lookup("map", "base_link", 0)
    assert not buffer.can_transform("map", "cam_front", S - 1)
    assert buffer.can_transform("map", "cam_front", S)


def test_unknown_and_disconnected_frames(buffer):
    with pytest.raises(ConnectivityError, match="unknown frame 'cam_back'"):
        buffer.lookup("map", "cam_back", S)
    buffer.add_static("odom", "imu", np.eye(4))
    with pytest.raises(ConnectivityError, match="'map' .* and 'imu' .* not connected"):
        buffer.lookup("map", "imu", S)
    assert not buffer.can_transform("map", "imu", S)


def test_history_is_pruned():
    buf = PoseBuffer(history_s=1.0)
    for k in range(21):  # 0 .. 2 s at 10 Hz
        buf.add("map", "base_link", k * S // 10, pose(0, float(k)))
    assert buf.time_range("map", "base_link") == (1 * S, 2 * S)
    with pytest.raises(ExtrapolationError, match=r"\[1000000000, 2000000000\] ns \(11 transforms\)"):
        buf.lookup("map", "base_link", 999_999_999)
    np.testing.assert_allclose(buf.lookup("map", "base_link", 1_050_000_000)[0, 3], 10.5)


def test_time_jump_raises_and_clear_keeps_static(buffer):
    with pytest.raises(TimeJumpError, match="older than the newest one at 2000000000 ns; call clear"):
        buffer.add("map", "base_link", S, pose(0, 0.0))
    buffer.clear()
    assert not buffer.can_transform("map", "base_link", 2 * S)
    buffer.add("map", "base_link", S // 2, pose(0, 3.0))
    np.testing.assert_allclose(buffer.lookup("map", "cam_front", S // 2), se3(None, [4.5, 0.0, 1.6]))


def test_same_stamp_replaces(buffer):
    buffer.add("map", "base_link", 2 * S, pose(0, 20.0))
    np.testing.assert_allclose(buffer.lookup("map", "base_link", 1_500_000_000), pose(0, 10.0), atol=1e-12)
    assert buffer.time_range("map", "base_link") == (S, 2 * S)


def test_tree_violations_and_bad_matrices(buffer):
    with pytest.raises(ValueError, match="already has parent 'map'"):
        buffer.add("odom", "base_link", 3 * S, np.eye(4))
    with pytest.raises(ValueError, match="cycle"):
        buffer.add_static("cam_front", "map", np.eye(4))
    with pytest.raises(ValueError, match="already static"):
        buffer.add("base_link", "cam_front", 3 * S, np.eye(4))
    with pytest.raises(ValueError, match="to itself"):
        buffer.add("map", "map", 3 * S, np.eye(4))
    with pytest.raises(ValueError, match=r"finite \(4, 4\)"):
        buffer.add("map", "base_link", 3 * S, np.full((4, 4), np.nan))
    with pytest.raises(ValueError, match="history_s"):
        PoseBuffer(history_s=0)
    with pytest.raises(ConnectivityError, match="no dynamic transform"):
        buffer.time_range("base_link", "cam_front")


def test_add_transforms_from_tf_tuples():
    buf = PoseBuffer()
    buf.add_transforms([StampedTransform("base_link", "cam_front", 0, se3(None, [1, 0, 0]))], static=True)
    buf.add_transforms([StampedTransform("map", "base_link", 0, pose(0, 0.0)),
                        StampedTransform("map", "base_link", S, pose(0, 2.0))])
    np.testing.assert_allclose(buf.lookup("map", "cam_front", S // 2), se3(None, [2, 0, 0]), atol=1e-12)
