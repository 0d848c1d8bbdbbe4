"""SE(3), quaternion, projection and point-in-box helpers against hand-computed values."""

from __future__ import annotations

import numpy as np
import pytest

from selfsup_motion_ros.core.geometry import (
    invert_se3, points_in_boxes, project_points, quat_to_rotation, rotation_to_quat, se3, se3_from_quat,
    transform_points, yaw_to_rotation,
)

pytestmark = pytest.mark.timeout(60)


def test_quaternion_of_yaw_90_rotates_x_to_y():
    half = np.sqrt(0.5)
    rot = quat_to_rotation([0.0, 0.0, half, half])
    np.testing.assert_allclose(rot @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(rot, yaw_to_rotation(np.pi / 2), atol=1e-12)


def test_quaternion_is_normalised_and_round_trips():
    rng = np.random.default_rng(1)
    for quat in rng.normal(size=(20, 4)):
        rot = quat_to_rotation(quat * 3.0)
        np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)
        back = rotation_to_quat(rot)
        unit = quat / np.linalg.norm(quat)
        assert np.isclose(abs(back @ unit), 1.0)


def test_rotation_to_quat_near_180_degrees():
    rot = yaw_to_rotation(np.pi - 1e-9)
    np.testing.assert_allclose(quat_to_rotation(rotation_to_quat(rot)), rot, atol=1e-9)


def test_zero_norm_quaternion_is_rejected():
    with pytest.raises(ValueError, match=r"zero norm: \[0.0, 0.0, 0.0, 0.0\]"):
        quat_to_rotation([0.0, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"zero norm: \[\[0.0, 0.0, 0.0, 1.0\], \[0.0, 0.0, 1e-13, 0.0\]\]"):
        quat_to_rotation([[0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 1e-13, 0.0]])
    with pytest.raises(ValueError, match=r"not finite: \[nan, 0.0, 0.0, 1.0\]"):
        quat_to_rotation([np.nan, 0.0, 0.0, 1.0])
    with pytest.raises(ValueError, match="4 components"):
        quat_to_rotation([1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"4 components .* shape \(\)"):
        quat_to_rotation(1.0)


def test_hand_computed_rotations_both_ways():
    half = np.sqrt(0.5)
    cases = [
        ([0.0, 0.0, half, half], [[0, -1, 0], [1, 0, 0], [0, 0, 1]]),   # 90 deg about z: x -> y, y -> -x
        ([half, 0.0, 0.0, half], [[1, 0, 0], [0, 0, -1], [0, 1, 0]]),   # 90 deg about x: y -> z
        ([1.0, 0.0, 0.0, 0.0], [[1, 0, 0], [0, -1, 0], [0, 0, -1]]),    # 180 deg about x
        ([0.5, 0.5, 0.5, 0.5], [[0, 0, 1], [1, 0, 0], [0, 1, 0]]),      # 120 deg about (1, 1, 1): x -> y -> z -> x
    ]
    for quat, rot in cases:
        np.testing.assert_allclose(quat_to_rotation(quat), rot, atol=1e-12)
        np.testing.assert_allclose(rotation_to_quat(np.array(rot, dtype=float)), quat, atol=1e-12)
    # Not normalised on input: (0, 0, 2, 2) is the 90 deg yaw as well.
    np.testing.assert_allclose(quat_to_rotation([0.0, 0.0, 2.0, 2.0]), cases[0][1], atol=1e-12)


def test_rotation_to_quat_has_non_negative_w():
    half = np.sqrt(0.5)
    # -q is the same rotation; the returned quaternion is the one with w >= 0.
    np.testing.assert_allclose(rotation_to_quat(quat_to_rotation([0.0, 0.0, -half, -half])), [0, 0, half, half],
                               atol=1e-12)
    rng = np.random.default_rng(2)
    for quat in rng.normal(size=(50, 4)):
        assert rotation_to_quat(quat_to_rotation(quat))[3] >= 0.0


def test_batched_quaternions_keep_their_shape():
    half = np.sqrt(0.5)
    quats = np.tile([0.0, 0.0, half, half], (2, 3, 1))
    quats[1, 2] = [0.0, 0.0, 0.0, 1.0]
    rot = quat_to_rotation(quats)
    assert rot.shape == (2, 3, 3, 3)
    np.testing.assert_allclose(rot[0, 1], yaw_to_rotation(np.pi / 2), atol=1e-12)
    np.testing.assert_allclose(rot[1, 2], np.eye(3), atol=1e-12)
    assert quat_to_rotation(np.zeros((0, 4))).shape == (0, 3, 3)


def test_se3_of_one_and_of_a_batch():
    T = se3(yaw_to_rotation(np.pi / 2), [1.0, 2.0, 3.0])
    np.testing.assert_allclose(T, [[0, -1, 0, 1], [1, 0, 0, 2], [0, 0, 1, 3], [0, 0, 0, 1]], atol=1e-12)
    rotations = np.stack([yaw_to_rotation(a) for a in (0.0, 0.5, 1.0)])
    batch = se3(rotations, np.arange(9.0).reshape(3, 3))
    assert batch.shape == (3, 4, 4) and se3().shape == (4, 4)
    for k in range(3):
        np.testing.assert_array_equal(batch[k], se3(rotations[k], np.arange(9.0).reshape(3, 3)[k]))
    assert se3(translation=np.zeros((2, 3))).shape == (2, 4, 4)  # identity rotations for each translation


def test_rotation_to_quat_rejects_bad_matrices():
    with pytest.raises(ValueError, match=r"must be \(3, 3\), got \(4, 4\)"):
        rotation_to_quat(np.eye(4))
    with pytest.raises(ValueError, match="not finite"):
        rotation_to_quat(np.full((3, 3), np.nan))
    with pytest.raises(ValueError):  # a reflection is no rotation
        rotation_to_quat(np.diag([1.0, 1.0, -1.0]))


def test_invert_and_transform_points():
    T = se3_from_quat([0.0, 0.0, np.sin(0.3), np.cos(0.3)], [1.0, -2.0, 0.5])
    np.testing.assert_allclose(invert_se3(T) @ T, np.eye(4), atol=1e-12)
    pts = np.array([[1.0, 0.0, 0.0, 7.0], [0.0, 2.0, 1.0, 9.0]], dtype=np.float32)
    moved = transform_points(se3(translation=[1.0, 2.0, 3.0]), pts)
    np.testing.assert_allclose(moved, [[2.0, 2.0, 3.0, 7.0], [1.0, 4.0, 4.0, 9.0]])
    assert moved.dtype == np.float32
    with pytest.raises(ValueError, match="points must be"):
        transform_points(T, np.zeros((3, 2)))


def test_projection_hand_computed_and_behind_camera():
    K = np.array([[100.0, 0.0, 50.0], [0.0, 100.0, 25.0], [0.0, 0.0, 1.0]])
    pts = np.array([[1.0, 0.5, 10.0], [0.0, 0.0, -3.0]])
    uv, depth = project_points(K, np.eye(4), pts)
    np.testing.assert_allclose(uv[0], [60.0, 30.0])
    assert np.isnan(uv[1]).all()
    np.testing.assert_allclose(depth, [10.0, -3.0])


def test_points_in_oriented_boxes():
    T = np.stack([se3(yaw_to_rotation(np.pi / 4), [0.0, 0.0, 0.0]), se3(None, [0.5, 0.0, 0.0])])
    sizes = np.array([[2.0, 0.2, 1.0], [0.4, 0.4, 1.0]])
    pts = np.array([[0.6, 0.6, 0.0], [0.6, -0.6, 0.0], [0.5, 0.0, 0.0], [0.0, 0.0, 0.0], [0.6, 0.6, 0.6]])
    # On the 45 deg diagonal -> box 0; off it -> none; box 1 only; both (first wins); above the box -> none.
    assert points_in_boxes(pts, T, sizes).tolist() == [0, -1, 1, 0, -1]
    with pytest.raises(ValueError, match="box poses"):
        points_in_boxes(pts, T, sizes[:1])


def test_points_in_boxes_margin_takes_surface_returns_not_the_ground_around():
    T = se3(None, [0.0, 0.0, 1.0])[None]  # a 2 m cube standing on z = 0
    sizes = np.array([[2.0, 2.0, 2.0]])
    pts = np.array([[1.05, 0.0, 1.0],    # 5 cm outside a side: a surface return with range noise
                    [0.0, 0.0, 2.08],    # 8 cm above the top
                    [1.05, 0.0, 0.05],   # the ground 5 cm beside the box: stays the ground
                    [0.5, 0.0, 0.05],    # inside the exact box, near its bottom
                    [1.15, 0.0, 1.0]])   # beyond the margin
    assert points_in_boxes(pts, T, sizes).tolist() == [-1, -1, -1, 0, -1]
    assert points_in_boxes(pts, T, sizes, margin=0.1).tolist() == [0, 0, -1, 0, -1]
    with pytest.raises(ValueError, match="margin"):
        points_in_boxes(pts, T, sizes, margin=-0.1)
