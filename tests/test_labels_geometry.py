"""Ego flow, bilinear sampling, the 2D -> 3D lift and the mask thresholds, on hand-computed values."""

from __future__ import annotations

import numpy as np
import pytest

from selfsup_motion_ros.core.geometry import invert_se3, se3, yaw_to_rotation
from selfsup_motion_ros.core.types import CameraCalibration
from selfsup_motion_ros.labels.config import MaskConfig
from selfsup_motion_ros.labels.ego_flow import CameraPair, dynamic_flow, ego_flow, sample_bilinear
from selfsup_motion_ros.labels.lift import lift_flow, lift_jacobian, reliable_lift_norm
from selfsup_motion_ros.labels.mask import camera_evidence, thresholds

K = np.array([[100.0, 0.0, 50.0], [0.0, 100.0, 40.0], [0.0, 0.0, 1.0]])
R_BODY_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def calib(width: int = 100, height: int = 80) -> CameraCalibration:
    return CameraCalibration(camera="cam", frame_id="cam", width=width, height=height, K=K)


def pair(T0: np.ndarray, T1: np.ndarray, *, dt_ns: int = 83_333_333, image1_shape=(80, 100, 3)) -> CameraPair:
    return CameraPair(calibration=calib(), image0=np.zeros((80, 100, 3), np.uint8),
                      image1=np.zeros(image1_shape, np.uint8), stamp0_ns=0, stamp1_ns=dt_ns, T_cam0_ref=T0,
                      T_cam1_ref=T1)


def forward_camera(height: float = 1.6) -> np.ndarray:
    """T_cam_ref of a camera at (0, 0, height) of an ego frame (x forward, z up) looking along +x."""
    return invert_se3(se3(R_BODY_OPTICAL, np.array([0.0, 0.0, height])))


def test_ego_flow_zero_for_still_camera():
    rng = np.random.default_rng(0)
    points = np.c_[rng.uniform(5, 30, 200), rng.uniform(-3, 3, 200), rng.uniform(0, 3, 200)]
    T = forward_camera()
    proj = ego_flow(points, pair(T, T))
    assert proj.visible.sum() > 50
    assert np.allclose(proj.ego[proj.visible], 0.0)


def test_ego_flow_hand_computed_forward_move():
    # Points in the first camera's optical frame; the camera moves 1 m forward (+z optical) between the frames.
    points = np.array([[1.0, 0.0, 10.0], [0.0, -1.0, 5.0]])
    proj = ego_flow(points, pair(np.eye(4), se3(translation=np.array([0.0, 0.0, -1.0]))))
    assert np.allclose(proj.uv0, [[60.0, 40.0], [50.0, 20.0]])
    assert np.allclose(proj.ego, [[100 / 9 - 10, 0.0], [0.0, -100 / 4 + 20]])


def test_points_behind_or_outside_are_not_visible():
    points = np.array([[0.0, 0.0, -5.0], [100.0, 0.0, 5.0], [0.0, 0.0, 5.0]])
    proj = ego_flow(points, pair(np.eye(4), np.eye(4)))
    assert proj.visible.tolist() == [False, False, True]
    assert np.all(np.isnan(proj.uv0[:2]))
    f2d = dynamic_flow(np.zeros((80, 100, 2), np.float32), proj)
    assert np.all(np.isnan(f2d[:2])) and np.allclose(f2d[2], 0)


def test_bilinear_sampling_and_bounds():
    v, u = np.mgrid[0:80, 0:100].astype(np.float32)
    image = np.stack([u, 2 * v], -1)
    uv = np.array([[10.25, 20.5], [99.0, 79.0], [0.0, 0.0]])
    assert np.allclose(sample_bilinear(image, uv), [[10.25, 41.0], [99.0, 158.0], [0.0, 0.0]])
    with pytest.raises(ValueError, match="inside the 100x80 image"):
        sample_bilinear(image, np.array([[100.5, 3.0]]))


def test_image_size_must_match_camera_info():
    with pytest.raises(ValueError, match="camera info says 100x80"):
        pair(np.eye(4), np.eye(4), image1_shape=(80, 90, 3))
    with pytest.raises(ValueError, match="not after the first"):
        pair(np.eye(4), np.eye(4), dt_ns=0)
    with pytest.raises(ValueError, match="finite"):
        pair(np.full((4, 4), np.nan), np.eye(4))


def _project(P: np.ndarray, pts: np.ndarray) -> np.ndarray:
    h = np.c_[pts, np.ones(len(pts))] @ P.T
    return h[:, :2] / h[:, 2:3]


def test_lift_inverts_known_horizontal_motion():
    rng = np.random.default_rng(1)
    points = np.c_[rng.uniform(5, 40, 100), rng.uniform(-8, 8, 100), rng.uniform(-1.5, 0.8, 100)]
    motion = np.c_[rng.uniform(-2, 2, 100), rng.uniform(-2, 2, 100), np.zeros(100)]
    P = K @ forward_camera()[:3, :]
    f3d = lift_flow(points, P, _project(P, points + motion))
    assert np.allclose(f3d, motion, atol=1e-6)


def test_lift_matches_per_point_solve_of_t_new():
    rng = np.random.default_rng(2)
    points = np.c_[rng.uniform(5, 20, 20), rng.uniform(-3, 3, 20), rng.uniform(0, 1, 20)]
    T = forward_camera() @ se3(yaw_to_rotation(0.2), np.array([0.3, -0.2, 0.0]))
    P = K @ T[:3, :]
    uv_end = _project(P, points) + rng.normal(0, 3, (20, 2))
    f3d = lift_flow(points, P, uv_end)
    for i, (x, y, z) in enumerate(points):
        T_new = np.c_[P[:, 0], P[:, 1], P[:, 2] * z + P[:, 3]]
        q = np.linalg.solve(T_new, np.r_[uv_end[i], 1.0])
        assert np.allclose(f3d[i], [q[0] / q[2] - x, q[1] / q[2] - y, 0.0])


def test_lift_unbounded_above_horizon_and_sensitive_near_camera_height():
    P = K @ forward_camera(1.6)[:3, :]
    point = np.array([[10.0, 0.0, 0.0]])
    # a flow moving a ground point's pixel above the horizon cannot be explained on its plane
    f3d = lift_flow(point, P, np.array([[50.0, 30.0]]))
    assert np.isinf(f3d[0, 0])
    heights = np.array([[10.0, 0.0, z] for z in (0.0, 1.0, 1.5, 1.59)])
    jac = lift_jacobian(heights, P, _project(P, heights))
    sens = np.linalg.norm(jac, ord=2, axis=(1, 2))
    assert np.all(np.diff(sens) > 0) and sens[-1] > 100 * sens[0]
    # finite differences agree with the analytic Jacobian for the ground point
    uv = _project(P, heights[:1])
    for j, step in enumerate(([0.01, 0.0], [0.0, 0.01])):
        numeric = (lift_flow(heights[:1], P, uv + step) - lift_flow(heights[:1], P, uv - step))[0, :2] / 0.02
        assert np.allclose(numeric, jac[0, :, j], rtol=1e-4)


def test_reliable_lift_norm_drops_noisy_direction():
    jac = np.array([[[0.1, 0.0], [0.0, 10.0]]])  # u: 0.1 m/px (well-posed), v: 10 m/px (depth, ill-posed)
    f2d = np.array([[3.0, 0.2]])
    norm, well_posed = reliable_lift_norm(jac, f2d, flow_noise=0.5, limit=1.0)
    assert norm[0] == pytest.approx(0.3) and not well_posed[0]
    norm, well_posed = reliable_lift_norm(jac, f2d, flow_noise=0.05, limit=1.0)
    assert norm[0] == pytest.approx(np.hypot(0.3, 2.0)) and well_posed[0]


def test_thresholds_scale_with_image_spacing():
    config = MaskConfig()
    assert thresholds(0.5, config=config) == (5.0, 1.0)
    tau2, tau3 = thresholds(1 / 12, config=config)
    assert tau2 == pytest.approx(0.8333, abs=1e-3) and tau3 == pytest.approx(0.1667, abs=1e-3)
    with pytest.raises(ValueError, match="image spacing"):
        thresholds(0.0, config=config)


def test_far_slow_object_caught_by_3d_test():
    # Points 35 m ahead moving 1.5 m sideways in 0.5 s move < 5 px in the image but exceed tau3D = 1 m.
    T = forward_camera()
    points = np.array([[35.0, 0.0, 0.2], [35.0, 3.0, 0.2]])
    P = K @ T[:3, :]
    uv0 = _project(P, points)
    moved = _project(P, points + [[0.0, 0.0, 0.0], [0.0, 1.5, 0.0]])
    flow = np.zeros((80, 100, 2), np.float32)
    flow[:, :] = moved[1] - uv0[1]  # the whole image moves like the second point
    ev = camera_evidence(points, pair(T, T, dt_ns=500_000_000), flow, config=MaskConfig(tau_2d=5.0))
    assert np.linalg.norm(ev.f2d[1]) < 5.0  # the 2D test alone would call it static
    assert ev.dynamic.tolist() == [True, True]
    assert np.allclose(ev.f3d[1, :2], [0.0, 1.5], atol=1e-6)


def test_dense_ego_flow_prefers_the_nearest_point_and_fills_gaps():
    from selfsup_motion_ros.labels.ego_flow import EgoFlow, dense_ego_flow, occluded_points

    uv = np.array([[4.0, 4.0], [5.0, 5.0], [60.0, 40.0]])
    proj = EgoFlow(uv0=uv, ego=np.array([[1.0, 0.0], [9.0, 9.0], [3.0, -1.0]]), visible=np.ones(3, bool),
                   depth0=np.array([5.0, 20.0, 8.0]))
    dense = dense_ego_flow(proj, 100, 80, cell=8)
    assert dense.shape == (80, 100, 2)
    assert np.allclose(dense[4, 4], [1.0, 0.0])  # the nearer of the two points in block (0, 0)
    assert np.allclose(dense[44, 60], [3.0, -1.0], atol=1e-5)
    assert np.all(np.isfinite(dense))
    # the far point behind the near one in the same 8 px block is occluded
    assert occluded_points(uv, proj.depth0, proj.visible, block=8).tolist() == [False, True, False]
    # At a working resolution the seed is the full one on a smaller grid, in full-resolution pixels.
    import cv2

    small = dense_ego_flow(proj, 100, 80, cell=8, size=(50, 40))
    assert small.shape == (40, 50, 2)
    assert np.allclose(small, cv2.resize(dense, (50, 40), interpolation=cv2.INTER_AREA), atol=0.5)
    assert np.allclose(small[22, 30], [3.0, -1.0], atol=0.05)


def test_points_on_a_depth_silhouette_are_found_on_both_sides():
    from selfsup_motion_ros.labels.ego_flow import EgoFlow, silhouette_points

    # A near object (5 m) over columns 40-59 in front of a wall at 20 m, 8 px blocks: block 7 (56-63) holds both
    # depths, so every block from 4 to 8 (columns 32-71) has both in its 3 x 3 neighbourhood.
    u = np.arange(0, 100, 2.0)
    uv = np.c_[u, np.full(len(u), 40.0)]
    depth = np.where((u >= 40) & (u < 60), 5.0, 20.0)
    visible = np.ones(len(u), bool)
    visible[0] = False
    edge = silhouette_points(uv, depth, visible, block=8)
    assert u[edge].tolist() == np.arange(32, 72, 2.0).tolist()
    assert not edge[0]  # not visible, not judged
    flat = silhouette_points(uv, np.full(len(u), 20.0) + 0.01 * u, visible, block=8)
    assert not flat.any()  # a slanted wall is no silhouette
    hidden = EgoFlow(uv0=uv, ego=np.zeros_like(uv), visible=visible, depth0=depth).without(edge)
    assert hidden.visible.tolist() == (visible & ~edge).tolist() and np.isnan(hidden.uv0[edge]).all()


def test_a_point_that_leaves_the_second_image_is_not_visible():
    # The camera slides 1 m left: a point 10 m ahead near the left edge (u = 5) moves 10 px right, one near the
    # right edge (u = 95) leaves the 100 px wide image.
    T1 = se3(translation=np.array([1.0, 0.0, 0.0]))
    points = np.array([[-4.5, 0.0, 10.0], [4.5, 0.0, 10.0]])
    proj = ego_flow(points, pair(np.eye(4), T1))
    assert proj.visible.tolist() == [True, False]
    assert np.allclose(proj.ego[0], [10.0, 0.0])


def test_flow_field_refuses_positions_outside_the_image():
    from selfsup_motion_ros.labels.ego_flow import FlowField

    field = FlowField(np.zeros((10, 20, 2), np.float32), (80, 40))
    assert field.at(np.array([[0.0, 0.0], [79.0, 39.0]])).shape == (2, 2)
    with pytest.raises(ValueError, match="inside the 80x40 image"):
        field.at(np.array([[80.5, 3.0]]))
    assert FlowField.of(field) is field and FlowField.of(np.zeros((4, 6, 2))).image_size == (6, 4)
