"""What real rigs add (``sim.realism``) and how the labels hold against it: rectification of distorting lenses, the
ego-flow tolerance of the 2D test and the refined second camera pose, on hand-made cameras and a small scene."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from selfsup_motion_ros.core.checks import InputError
from selfsup_motion_ros.core.geometry import se3, yaw_to_rotation
from selfsup_motion_ros.core.types import NS_PER_S, CameraCalibration, CameraFrame
from selfsup_motion_ros.labels.config import MaskConfig
from selfsup_motion_ros.labels.ego_flow import CameraPair, dynamic_flow, ego_flow
from selfsup_motion_ros.labels.ego_refine import refine_second_pose
from selfsup_motion_ros.labels.frame_interval import fit_frame_interval
from selfsup_motion_ros.labels.mask import judge_points
from selfsup_motion_ros.labels.rectify import Rectifier, rectify_maps
from selfsup_motion_ros.sim.config import RealismConfig, SimConfig
from selfsup_motion_ros.sim.realism import distort, distortion_maps, noisy_pose
from selfsup_motion_ros.sim.scene import EgoPose, simulate_scene

K = np.array([[200.0, 0.0, 99.5], [0.0, 200.0, 59.5], [0.0, 0.0, 1.0]])
BARREL = (-0.28, 0.08, 0.0005, -0.0003, 0.0)


def _calibration(D=(0.0,) * 5, model="plumb_bob") -> CameraCalibration:
    return CameraCalibration(camera="cam", frame_id="cam", width=200, height=120, K=K, D=np.asarray(D, np.float64),
                             distortion_model=model)


def test_a_distorted_image_is_rectified_back_to_the_pinhole_image():
    u, v = np.meshgrid(np.arange(200), np.arange(120))
    pattern = 127 + 100 * np.sin(u / 6.0) * np.cos(v / 5.0)  # smooth: resampling alone changes it little
    pinhole = np.stack([pattern, pattern[::-1], pattern[:, ::-1]], axis=-1).astype(np.uint8)
    recorded = distort(pinhole, distortion_maps(K, np.array(BARREL), (200, 120)))
    calibration = _calibration(BARREL)
    rectified = Rectifier().rectify(calibration, recorded)
    centre = (slice(10, 110), slice(15, 185))  # the corners of a barrel image hold no pinhole pixels
    recorded_error = np.abs(recorded[centre].astype(int) - pinhole[centre]).mean()
    rectified_error = np.abs(rectified[centre].astype(int) - pinhole[centre]).mean()
    assert recorded_error > 10 and rectified_error < 0.1 * recorded_error  # measured: 12.3 and 0.42
    assert not Rectifier.rectified(calibration).D.any() and Rectifier.rectified(calibration).K is calibration.K
    undistorted = _calibration()
    assert Rectifier().rectify(undistorted, recorded) is recorded  # no distortion: the image as it is
    with pytest.raises(InputError, match="distortion model 'kannala' .* cannot be undone"):
        rectify_maps(_calibration(BARREL, model="kannala"))
    assert rectify_maps(_calibration((0.1, 0.01, 0.0, 0.0), model="equidistant"))[0].shape == (120, 200)


def _forward_pair(T1: np.ndarray, *, dt_ns: int = 83_333_333) -> CameraPair:
    return CameraPair(calibration=_calibration(), image0=np.zeros((120, 200, 3), np.uint8),
                      image1=np.zeros((120, 200, 3), np.uint8), stamp0_ns=0, stamp1_ns=dt_ns, T_cam0_ref=np.eye(4),
                      T_cam1_ref=T1)


def _wall_points(rng) -> np.ndarray:
    """Points on a fronto-parallel wall 8 m ahead in the first camera's optical frame (x right, y down, z ahead)."""
    return np.c_[rng.uniform(-3.5, 3.5, 3000), rng.uniform(-2.2, 2.2, 3000), np.full(3000, 8.0)]


def _flow_of(T1_true: np.ndarray) -> np.ndarray:
    """(H, W, 2) optical flow of the wall for a camera that really moved by ``T1_true``."""
    u, v = np.meshgrid(np.arange(200, dtype=np.float64), np.arange(120, dtype=np.float64))
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], axis=-1) * 8.0
    moved = rays @ T1_true[:3, :3].T + T1_true[:3, 3]
    uv1 = np.stack([K[0, 0] * moved[..., 0] / moved[..., 2] + K[0, 2], K[1, 1] * moved[..., 1] / moved[..., 2]
                    + K[1, 2]], axis=-1)
    return (uv1 - np.stack([u, v], axis=-1)).astype(np.float32)


def test_the_2d_test_tolerates_a_share_of_the_ego_flow():
    # The camera moves 1 m ahead: a point 8 m ahead at (3, 0) moves 3/7 - 3/8 = 0.054 m-per-m, 10.7 px of ego flow.
    T1 = se3(translation=[0.0, 0.0, -1.0])
    pair = _forward_pair(T1)
    points = np.array([[3.0, 0.0, 8.0]])
    projection = ego_flow(points, pair)
    assert projection.ego[0, 0] == pytest.approx(200 * (3 / 7 - 3 / 8))
    # tau2D at 12 Hz is 5 px * (1/12 s) / 0.5 s = 0.83 px; 10 % of the ego flow is 1.07 px.
    for residual_px, tolerance, dynamic in ((0.9, 0.0, True), (0.9, 0.1, False), (1.35, 0.1, True)):
        config = MaskConfig(tau_2d=5.0, tau_3d=100.0, ego_flow_tolerance=tolerance, lift_flow_noise=0.0)
        f2d = np.array([[residual_px, 0.0]], np.float32)
        assert judge_points(points, pair, projection, f2d, config=config).dynamic.tolist() == [dynamic]
    with pytest.raises(ValueError, match="ego_flow_tolerance"):
        MaskConfig(ego_flow_tolerance=1.0)


def test_the_second_pose_is_refined_from_the_flow_most_points_agree_on():
    rng = np.random.default_rng(1)
    points = _wall_points(rng)
    T1_true = se3(yaw_to_rotation(np.radians(0.5)), [0.1, 0.0, -1.0])  # what the camera did
    recorded = _forward_pair(se3(translation=[0.0, 0.0, -1.0]))  # what the stamps and poses say
    flow = _flow_of(T1_true)
    projection = ego_flow(points, recorded)
    before = np.linalg.norm(dynamic_flow(flow, projection)[projection.visible], axis=1)
    assert np.median(before) > 1.0  # over tau2D (0.83 px at 12 Hz): static points would read as moving
    refined, after_projection, refinement = refine_second_pose(points, recorded, projection, flow, inlier_px=4.0)
    assert refinement.used and refinement.inliers >= 0.9 * refinement.points
    after = np.linalg.norm(dynamic_flow(flow, after_projection)[after_projection.visible], axis=1)
    assert np.percentile(after, 95) < 0.1
    assert np.abs(refined.T_cam1_ref - T1_true).max() < 1e-3
    # A correction larger than a recording error can be is not used: the recorded pose stands.
    far = _flow_of(se3(translation=[1.5, 0.0, -1.0]))
    kept, kept_projection, refused = refine_second_pose(points, recorded, projection, far, inlier_px=4.0,
                                                        max_shift_m=0.5)
    assert not refused.used and kept is recorded and kept_projection is projection


def test_the_second_pose_of_a_rolling_shutter_pair_is_refined_under_the_same_row_model():
    # Sideways at 10 m/s with a 30 ms readout, and the recorded second pose 0.4 deg off in pan. Each LiDAR point is
    # where a pixel of the first image sees the wall 8 m ahead at that row's exposure; its flow is the row model's
    # under the true pose. PnP fits one pose for the whole image: fed the flow as it is, it takes the rows' shear
    # for camera motion, which the ego flow then adds again.
    velocity = np.array([10.0, 0.0, 0.0])
    true = dataclasses.replace(_moving_pair(velocity, readout_s=0.03),
                               T_cam1_ref=se3(Rotation.from_euler("y", 0.4, degrees=True).as_matrix(), -velocity / 12))
    u, v = np.meshgrid(np.arange(200, dtype=np.float64), np.arange(120, dtype=np.float64))
    delay = 0.03 * (v / 119 - 0.5)
    points = np.stack([(u - K[0, 2]) / K[0, 0] * 8.0 + delay * velocity[0], (v - K[1, 2]) / K[1, 1] * 8.0,
                       np.full_like(u, 8.0)], axis=-1).reshape(-1, 3)
    flow = np.nan_to_num(ego_flow(points, true).ego.reshape(120, 200, 2)).astype(np.float32)  # 0: left the image
    recorded = _moving_pair(velocity, readout_s=0.03)
    projection = ego_flow(points, recorded)
    assert np.median(np.linalg.norm(dynamic_flow(flow, projection)[projection.visible], axis=1)) > 1.0
    refined, after_projection, refinement = refine_second_pose(points, recorded, projection, flow, inlier_px=4.0)
    assert refinement.used and refinement.turn_deg == pytest.approx(0.4, abs=0.02)
    after = np.linalg.norm(dynamic_flow(flow, after_projection)[after_projection.visible], axis=1)
    assert np.percentile(after, 95) < 0.1  # under tau2D (0.83 px at 12 Hz) by far
    assert refined.readout_s == 0.03 and refined.T_cam1_rate is recorded.T_cam1_rate
    # a rig whose poses are known to be off by less (labels.mask.refine_max_turn) keeps its recorded pose
    kept, _, refused = refine_second_pose(points, recorded, projection, flow, inlier_px=4.0, max_turn_deg=0.3)
    assert not refused.used and kept is recorded
    with pytest.raises(ValueError, match="refine_max_turn"):
        MaskConfig(refine_max_turn=0.0)


def test_realism_stamps_distortion_and_pose_noise_in_the_simulated_stream():
    realism = RealismConfig(camera_stamp_offset=0.02, distortion=BARREL, pose_noise_m=0.05, pose_noise_deg=0.2,
                            rolling_shutter=0.03, rolling_shutter_bands=2, exposure_jitter=0.1)
    clean = SimConfig(resolution=(64, 36))
    real = dataclasses.replace(clean, realism=realism)
    streams = {name: list(simulate_scene(c, seed=3, duration_s=0.5)) for name, c in (("clean", clean),
                                                                                     ("real", real))}
    stamps = [e.stamp_ns for e in streams["real"]]
    assert stamps == sorted(stamps)  # still one time-ordered stream
    frames = {name: [e.data for e in s if isinstance(e.data, CameraFrame)] for name, s in streams.items()}
    offsets = {(r.stamp_ns - c.stamp_ns) for c, r in zip(frames["clean"], frames["real"]) if c.camera == r.camera}
    assert offsets == {round(0.02 * NS_PER_S)}  # every image stamped 20 ms after its exposure
    calibrations = [e.data for e in streams["real"] if isinstance(e.data, CameraCalibration)]
    assert all(np.allclose(c.D, BARREL) for c in calibrations)
    assert not any(np.array_equal(c.image, r.image) for c, r in zip(frames["clean"], frames["real"]))
    poses = [e.data for e in streams["real"] if isinstance(e.data, EgoPose)]
    again = noisy_pose(realism, np.eye(4), seed=3, stamp_ns=poses[0].stamp_ns)
    assert np.array_equal(again, noisy_pose(realism, np.eye(4), seed=3, stamp_ns=poses[0].stamp_ns))
    assert 0 < np.abs(again[:2, 3]).max() < 0.5 and not np.allclose(again[:3, :3], np.eye(3))
    with pytest.raises(ValueError, match="rolling_shutter_bands"):
        RealismConfig(rolling_shutter_bands=0)


def _moving_pair(velocity: np.ndarray, *, recorded_s: float = 1 / 12, readout_s: float = 0.0) -> CameraPair:
    """A camera translating at ``velocity`` [m/s] (optical axes), its second image recorded ``recorded_s`` later."""
    rate = np.zeros((4, 4))
    rate[:3, 3] = -np.asarray(velocity, dtype=np.float64)  # T_cam_ref moves the world the other way
    return CameraPair(calibration=_calibration(), image0=np.zeros((120, 200, 3), np.uint8),
                      image1=np.zeros((120, 200, 3), np.uint8), stamp0_ns=0,
                      stamp1_ns=round(recorded_s * NS_PER_S), T_cam0_ref=np.eye(4),
                      T_cam1_ref=se3(translation=-np.asarray(velocity) * recorded_s), T_cam0_rate=rate,
                      T_cam1_rate=rate, readout_s=readout_s)


def test_the_second_exposure_time_is_fitted_to_the_flow_of_static_points():
    rng = np.random.default_rng(2)
    points = _wall_points(rng)
    velocity = np.array([8.0, 0.0, 12.0])  # ahead and across; the second image was exposed 8 ms after its stamp
    recorded = _moving_pair(velocity)
    flow = _flow_of(se3(translation=-velocity * (1 / 12 + 0.008)))
    projection = ego_flow(points, recorded)
    static = np.ones(len(points), dtype=bool)
    static[np.abs(points[:, 0]) < 1.0] = False  # what the ground estimate does not vouch for is not fitted
    before = np.linalg.norm(dynamic_flow(flow, projection)[projection.visible], axis=1)
    assert np.median(before) > 1.0  # over tau2D: the static wall would read as moving
    fitted, fit = fit_frame_interval(points, recorded, projection, flow, static=static, max_error_s=0.03)
    assert fit.used and fit.error_s == pytest.approx(0.008, abs=2e-4)
    assert fit.points == (static & projection.visible).sum()
    assert np.percentile(np.linalg.norm(dynamic_flow(flow, fitted)[fitted.visible], axis=1), 95) < 0.1
    # a fifth of the static points flowing otherwise (a misjudged ground point, a flow error) is trimmed away
    wrong = flow.copy()
    wrong[:, :40] += 6.0
    _, robust = fit_frame_interval(points, recorded, projection, wrong, static=static, max_error_s=0.03)
    assert robust.error_s == pytest.approx(0.008, abs=5e-4)
    # a fit beyond what a stamp can be off is not used; a standing camera keeps its stamps
    far = _flow_of(se3(translation=-velocity * (1 / 12 + 0.05)))
    kept, refused = fit_frame_interval(points, recorded, projection, far, static=static, max_error_s=0.03)
    assert not refused.used and kept is projection
    still = _moving_pair(np.zeros(3))
    _, standing = fit_frame_interval(points, still, ego_flow(points, still), flow, static=static, max_error_s=0.03)
    assert standing.error_s == 0.0
    with pytest.raises(ValueError, match=r"static must be \(3000,\)"):
        fit_frame_interval(points, recorded, projection, flow, static=static[:10], max_error_s=0.03)


def test_a_rolling_shutter_poses_each_point_at_its_row():
    # Sideways at 10 m/s with a 30 ms readout: the top row was exposed 15 ms before the stamp, the bottom one
    # 15 ms after, so a wall point 8 m ahead at the top sits 100 px * 10 m/s * 15 ms / 8 m = 1.875 px further right.
    velocity = np.array([10.0, 0.0, 0.0])
    points = np.array([[0.0, -K[1, 2] / K[1, 1] * 8.0, 8.0], [0.0, 0.0, 8.0],
                       [0.0, (119 - K[1, 2]) / K[1, 1] * 8.0, 8.0]])  # rows 0, the centre and 119
    shutter = ego_flow(points, _moving_pair(velocity, readout_s=0.03))
    plain = ego_flow(points, _moving_pair(velocity))
    shift = K[0, 0] * 10.0 * 0.015 / 8.0
    row_offset = (np.array([0.0, K[1, 2], 119.0]) / 119 - 0.5) * 2  # -1 at the top, +1 at the bottom
    assert np.allclose(shutter.uv0[:, 0] - plain.uv0[:, 0], -row_offset * shift, atol=1e-9)
    assert np.allclose(shutter.ego, plain.ego, atol=1e-9)  # the same readout in both images: the flow stays
    with pytest.raises(ValueError, match="needs T_cam0_rate and T_cam1_rate"):
        dataclasses.replace(_moving_pair(velocity), T_cam0_rate=None, readout_s=0.03)
    with pytest.raises(ValueError, match="readout must be in"):
        _moving_pair(velocity, readout_s=0.1)


def test_the_lift_of_a_rolling_shutter_point_starts_at_the_stamps_pose():
    # Base-link axes (x ahead, y left, z up, the lift's horizontal planes); the camera looks ahead and moves left at
    # 10 m/s with a 30 ms readout. A static wall 8 m ahead flows exactly by its ego flow, row by row: no 3D motion,
    # where lifting from its rows' pixels read the readout's shift (0.13 m at its top row) as motion.
    base_to_optical = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
    velocity = np.array([0.0, 10.0, 0.0])  # base_link
    rate = np.zeros((4, 4))
    rate[:3, 3] = -base_to_optical @ velocity
    T0 = se3(rotation=base_to_optical)
    T1 = T0.copy()
    T1[:3, 3] = -base_to_optical @ velocity / 12
    pair = CameraPair(calibration=_calibration(), image0=np.zeros((120, 200, 3), np.uint8),
                      image1=np.zeros((120, 200, 3), np.uint8), stamp0_ns=0, stamp1_ns=round(NS_PER_S / 12),
                      T_cam0_ref=T0, T_cam1_ref=T1, T_cam0_rate=rate, T_cam1_rate=rate, readout_s=0.03)
    heights = np.array([-2.0, -1.5, -1.0, -0.5, -0.25, 0.25, 0.5, 1.0, 2.0])  # rows 10-109 (0: the camera's plane)
    points = np.column_stack([np.full(9, 8.0), np.linspace(-3.0, 3.0, 9), heights])
    projection = ego_flow(points, pair)
    assert projection.visible.all()
    config = MaskConfig(ego_flow_tolerance=0.0, lift_flow_noise=0.0)
    still = judge_points(points, pair, projection, np.zeros((9, 2)), config=config)
    np.testing.assert_allclose(still.f3d, 0.0, atol=1e-9)
    assert not still.dynamic.any()
    # a point whose flow is 2 px more to the left than its ego flow moved left: f3D 2 px x 8 m / 200 px = 0.08 m
    f2d = np.zeros((9, 2))
    f2d[4, 0] = -2.0
    moved = judge_points(points, pair, projection, f2d, config=config)
    np.testing.assert_allclose(moved.f3d[4], [0.0, 0.08, 0.0], atol=1e-3)
    assert moved.dynamic.tolist() == [False] * 4 + [True] + [False] * 4
