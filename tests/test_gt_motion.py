"""Ground-truth BEV motion: box motion, the majority rule, invalid cells, ego-motion compensation."""

import numpy as np
import pytest

from selfsup_motion_ros.core.bev import GridConfig
from selfsup_motion_ros.core.geometry import invert_se3, rotation_to_quat, se3, yaw_to_rotation
from selfsup_motion_ros.core.types import BoxSet, TrackedBox
from selfsup_motion_ros.data.gt_motion import (
    boxes_at_horizons, gt_bev_motion, gt_point_motion, interpolate_boxes,
)

HORIZONS = (0.5, 1.0, -0.5)
SMALL = GridConfig(x_range=(0.0, 4.0), y_range=(0.0, 4.0), z_range=(-3.0, 2.0), cell_size=1.0)


def box(instance, x, y, *, yaw=0.0, size=(4.0, 2.0, 1.5), category="vehicle.car"):
    return TrackedBox(instance_id=instance, category=category, T_frame_box=se3(yaw_to_rotation(yaw), [x, y, 0.0]),
                      size=np.array(size, dtype=float))


def box_set(stamp_ns, boxes):
    return BoxSet(stamp_ns=stamp_ns, frame_id="map", boxes=boxes)


def car_at_velocity(vx, vy, x0, y0):
    """Boxes of one car moving at (vx, vy) m/s in map, at t = 0 and each horizon."""
    now = box_set(0, [box("car", x0, y0)])
    at = {h: box_set(int(h * 1e9), [box("car", x0 + vx * h, y0 + vy * h)]) for h in HORIZONS}
    return now, at


def points_around(x, y, half=1.0, n=5):
    g = np.linspace(-half, half, n)
    xs, ys = np.meshgrid(x + g, y + g)
    return np.stack([xs.ravel(), ys.ravel(), np.zeros(xs.size), np.ones(xs.size)], axis=1).astype(np.float32)


def test_moving_box_cells_move_by_velocity_times_horizon():
    grid = GridConfig(x_range=(-16.0, 16.0), y_range=(-16.0, 16.0), cell_size=0.5)
    now, at = car_at_velocity(5.0, 0.0, 10.0, 0.0)
    gt = gt_bev_motion(points_around(10.0, 0.0), now, at, np.eye(4), grid, HORIZONS, box_margin=0.0)
    moving = gt.instance == 1
    assert moving.sum() > 0 and np.all(gt.valid[moving])
    for k, h in enumerate(HORIZONS):
        np.testing.assert_allclose(gt.displacement[k][moving], [[5.0 * h, 0.0]] * moving.sum(), atol=1e-5)
    assert np.all(gt.displacement[:, ~gt.non_empty] == 0)
    assert gt.instance_ids == ("car",) and gt.categories == ("vehicle.car",)
    assert set(np.unique(gt.category[moving])) == {0}


def test_displacement_is_in_current_ego_axes():
    # Ego at (3, -2) facing +y of the map (yaw 90 deg): map +x is ego -y.
    T_map_ego = se3(yaw_to_rotation(np.pi / 2), [3.0, -2.0, 0.0])
    T_ego_map = invert_se3(T_map_ego)
    now, at = car_at_velocity(4.0, 0.0, 3.0, 8.0)  # 10 m ahead of the ego
    pts_map = points_around(3.0, 8.0)
    pts_ego = pts_map.copy()
    pts_ego[:, :3] = pts_map[:, :3] @ T_ego_map[:3, :3].T + T_ego_map[:3, 3]
    grid = GridConfig(x_range=(-16.0, 16.0), y_range=(-16.0, 16.0), cell_size=0.5)
    gt = gt_bev_motion(pts_ego, now, at, T_ego_map, grid, HORIZONS, box_margin=0.0)
    moving = gt.instance == 1
    np.testing.assert_allclose(gt.displacement[1][moving], [[0.0, -4.0]] * moving.sum(), atol=1e-5)


def test_static_world_seen_by_moving_ego_has_zero_motion():
    rng = np.random.default_rng(0)
    pts_map = np.c_[rng.uniform(-20, 20, (500, 2)) + [100.0, 50.0], rng.uniform(-1, 1, 500), np.ones(500)]
    parked = box("parked", 105.0, 52.0)
    now = box_set(0, [parked])
    at = {h: box_set(int(h * 1e9), [parked]) for h in HORIZONS}
    grid = GridConfig(x_range=(-32.0, 32.0), y_range=(-32.0, 32.0), cell_size=1.0)
    for yaw, t in [(0.3, [98.0, 47.0]), (2.0, [102.0, 53.0])]:  # the ego drives and turns; the world stays put
        T_ego_map = invert_se3(se3(yaw_to_rotation(yaw), [*t, 0.0]))
        pts_ego = pts_map.copy()
        pts_ego[:, :3] = pts_map[:, :3] @ T_ego_map[:3, :3].T + T_ego_map[:3, 3]
        gt = gt_bev_motion(pts_ego, now, at, T_ego_map, grid, HORIZONS, box_margin=0.0)
        assert gt.non_empty.sum() > 100
        assert np.array_equal(gt.valid, gt.non_empty)
        assert np.abs(gt.displacement).max() < 1e-9
        assert np.any(gt.instance == 1)  # the parked car was found, and did not move either


def majority_case():
    # A: x in [0, 1.5], y in [0.2, 0.8]; B: x in [1.3, 1.7], y in [0.87, 0.97]; C: around (2.5, 2.5).
    box_a = box("A", 0.75, 0.5, size=(1.5, 0.6, 1.0))
    box_b = box("B", 1.5, 0.92, size=(0.4, 0.1, 1.0), category="human.pedestrian.adult")
    box_c = box("C", 2.5, 2.5, size=(0.5, 0.5, 1.0))
    pts = np.array([
        [0.3, 0.5], [0.6, 0.5], [0.9, 0.5], [0.5, 0.1],  # cell (0, 0): 3 of A, 1 background -> A
        [1.2, 0.5], [1.8, 0.5], [1.5, 0.92],             # cell (0, 1): A, background, B, 1/3 each -> invalid
        [0.5, 1.5], [0.7, 1.2],                          # cell (1, 0): background only -> 0
        [2.5, 2.5],                                      # cell (2, 2): C, which has no box at -0.5 s
        [3.5, 3.5],                                      # cell (3, 3): above the z crop -> empty
    ])
    z = np.zeros(len(pts))
    z[-1] = 5.0
    pts = np.c_[pts, z, np.ones(len(pts))].astype(np.float32)
    now = box_set(0, [box_a, box_b, box_c])
    at = {}
    for h in HORIZONS:
        shifted = [box("A", 0.75 + h, 0.5, size=(1.5, 0.6, 1.0)), box("B", 1.5, 0.92 - h, size=(0.4, 0.1, 1.0))]
        if h > 0:
            shifted.append(box("C", 2.5, 2.5 + 2 * h, size=(0.5, 0.5, 1.0)))
        at[h] = box_set(int(h * 1e9), shifted)
    return pts, now, at


def test_majority_rule_and_invalid_cells():
    pts, now, at = majority_case()
    gt = gt_bev_motion(pts, now, at, np.eye(4), SMALL, HORIZONS, box_margin=0.0)
    # Row is y, column is x.
    assert gt.instance[0, 0] == 1 and gt.valid[0, 0]
    np.testing.assert_allclose(gt.displacement[:, 0, 0], [[0.5, 0.0], [1.0, 0.0], [-0.5, 0.0]], atol=1e-6)
    assert gt.non_empty[0, 1] and gt.instance[0, 1] == -1 and not gt.valid_per_horizon[:, 0, 1].any()
    assert gt.instance[1, 0] == 0 and gt.valid[1, 0] and np.all(gt.displacement[:, 1, 0] == 0)
    assert gt.instance[2, 2] == 3
    assert gt.valid_per_horizon[:, 2, 2].tolist() == [True, True, False] and not gt.valid[2, 2]
    np.testing.assert_allclose(gt.displacement[1, 2, 2], [0.0, 2.0], atol=1e-6)
    assert not gt.non_empty[3, 3]
    assert gt.non_empty.sum() == 4
    assert gt.categories == ("human.pedestrian.adult", "vehicle.car")
    assert gt.category[0, 0] == 1 and gt.category[1, 0] == -1
    # The per-point view: C's point is invalid at -0.5 s only; B's point moves along -y.
    pm = gt.points
    assert pm.instance.tolist() == [1, 1, 1, 0, 1, 0, 2, 0, 0, 3, 0]
    assert pm.valid[:, 9].tolist() == [True, True, False]
    np.testing.assert_allclose(pm.displacement[1, 6], [0.0, -1.0, 0.0], atol=1e-6)


def test_rotating_box_moves_points_rigidly():
    now = box_set(0, [box("r", 0.0, 0.0, size=(4.0, 4.0, 2.0))])
    turned = box_set(1, [box("r", 0.0, 0.0, yaw=np.pi / 2, size=(4.0, 4.0, 2.0))])
    pts = np.array([[1.0, 0.0, 0.0, 1.0], [0.0, 1.5, 0.0, 1.0]])
    pm = gt_point_motion(pts, now, {1.0: turned}, np.eye(4), [1.0], box_margin=0.0)
    np.testing.assert_allclose(pm.displacement[0], [[-1.0, 1.0, 0.0], [-1.5, -1.5, 0.0]], atol=1e-6)


def test_interpolate_boxes_slerps_and_refuses_outside_span():
    a = box_set(0, [box("x", 0.0, 0.0), box("only_first", 5.0, 5.0)])
    b = box_set(1_000_000_000, [box("x", 2.0, 4.0, yaw=np.pi / 2)])
    mid = interpolate_boxes([a, b], 500_000_000)
    assert [m.instance_id for m in mid.boxes] == ["x"]
    np.testing.assert_allclose(mid.boxes[0].T_frame_box[:2, 3], [1.0, 2.0])
    np.testing.assert_allclose(rotation_to_quat(mid.boxes[0].T_frame_box[:3, :3]),
                               [0.0, 0.0, np.sin(np.pi / 8), np.cos(np.pi / 8)], atol=1e-9)
    assert interpolate_boxes([a, b], 999_999_999).boxes[0].T_frame_box[0, 3] == 2.0  # within tolerance
    with pytest.raises(ValueError, match="outside"):
        interpolate_boxes([a, b], 2_000_000_000)
    with pytest.raises(ValueError, match="sorted"):
        interpolate_boxes([b, a], 0)


def test_bad_inputs_are_refused():
    now, at = car_at_velocity(1.0, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match=r"horizon\(s\) \[2.0\]"):
        gt_bev_motion(points_around(0.0, 0.0), now, at, np.eye(4), SMALL, (1.0, 2.0), box_margin=0.0)
    with pytest.raises(ValueError, match="points_ego"):
        gt_bev_motion(np.zeros((3, 2)), now, at, np.eye(4), SMALL, HORIZONS, box_margin=0.0)
    odd = {h: BoxSet(stamp_ns=0, frame_id="odom", boxes=[]) for h in HORIZONS}
    with pytest.raises(ValueError, match="one frame"):
        gt_bev_motion(points_around(0.0, 0.0), now, odd, np.eye(4), SMALL, HORIZONS, box_margin=0.0)


def test_boxes_at_horizons_from_keyframes():
    # nuScenes-like: keyframes every 0.5 s; a car at 4 m/s along x.
    sets = [box_set(i * 500_000_000, [box("car", 2.0 * i, 0.0)]) for i in range(4)]
    at = boxes_at_horizons(sets, 500_000_000, HORIZONS)
    assert sorted(at) == [-0.5, 0.5, 1.0]
    assert [at[h].boxes[0].T_frame_box[0, 3] for h in HORIZONS] == [4.0, 6.0, 0.0]
    mid = boxes_at_horizons(sets, 750_000_000, (0.5,))
    assert mid[0.5].boxes[0].T_frame_box[0, 3] == pytest.approx(5.0)
    with pytest.raises(ValueError, match="outside"):
        boxes_at_horizons(sets, 1_500_000_000, HORIZONS)  # +0.5 s is past the last keyframe


def test_box_margin_keeps_noisy_surface_returns_on_their_object():
    # A car's side face at y = -1 seen from the ego, its returns scattered 3 cm to either side by range noise:
    # without a margin the outer half is background (a still cell next to a moving one), with it all of it moves.
    grid = GridConfig(x_range=(-16.0, 16.0), y_range=(-16.0, 16.0), cell_size=0.5)
    now, at = car_at_velocity(5.0, 0.0, 10.0, 0.0)
    side = np.stack([np.linspace(8.2, 11.8, 10), np.full(10, -1.0), np.full(10, 0.3), np.ones(10)], axis=1)
    side[::2, 1] -= 0.03
    side[1::2, 1] += 0.03
    exact = gt_point_motion(side, now, at, np.eye(4), HORIZONS, box_margin=0.0)
    grown = gt_point_motion(side, now, at, np.eye(4), HORIZONS, box_margin=0.1)
    assert (exact.instance > 0).tolist() == [False, True] * 5
    assert (grown.instance > 0).all()
    np.testing.assert_allclose(grown.displacement[HORIZONS.index(1.0), :, 0], 5.0, atol=1e-5)
    gt = gt_bev_motion(side.astype(np.float32), now, at, np.eye(4), grid, HORIZONS, box_margin=0.1)
    assert (gt.instance[gt.non_empty] == 1).all()
