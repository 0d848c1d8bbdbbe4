"""Simulated LiDAR and cameras: point count, beam layout, hits on the right surfaces, intrinsics, and LiDAR points
projected into a camera landing on the object the renderer drew there."""

import dataclasses
import math

import numpy as np
import pytest

from selfsup_motion_ros.core.geometry import (
    invert_se3, points_in_boxes, project_points, se3, transform_points, yaw_to_rotation,
)
from selfsup_motion_ros.evaluation.config import EvalConfig
from selfsup_motion_ros.sim.camera import calibration, intrinsics
from selfsup_motion_ros.sim.config import SimConfig
from selfsup_motion_ros.sim.layout import generate_world
from selfsup_motion_ros.sim.rig import Rig
from selfsup_motion_ros.sim.scene import cast_sweep
from selfsup_motion_ros.sim.world import EGO_INDEX, GROUND_ID, NO_HIT_ID

CONFIG = dataclasses.replace(SimConfig(), resolution=(480, 270))
SWEEP = 40  # t = 2.0 s


@pytest.fixture(scope="module")
def scene():
    world = generate_world(CONFIG, seed=21, duration_s=4.0)
    rig = Rig(CONFIG)
    return world, rig, cast_sweep(world, rig, SWEEP)


def test_point_count_and_fields(scene):
    _, rig, returns = scene
    n = len(returns.points)
    assert rig.lidar.ray_count == 32 * 1085
    assert 25_000 <= n <= rig.lidar.ray_count, n
    assert returns.points.dtype == np.float32 and returns.points.shape == (n, 4)
    assert returns.ring.dtype == np.uint16 and returns.instance.shape == (n,)
    assert 0.0 <= returns.points[:, 3].min() and returns.points[:, 3].max() <= 255.0
    rng = np.linalg.norm(returns.points[:, :3], axis=1)
    assert rng.min() >= CONFIG.lidar.min_range - 0.1 and rng.max() <= CONFIG.lidar.max_range + 0.1


def test_beam_layout_measured_from_points(scene):
    _, _, returns = scene
    p = returns.points.astype(np.float64)
    elevation = np.degrees(np.arctan2(p[:, 2], np.hypot(p[:, 0], p[:, 1])))
    ordered = np.sort(elevation)
    clusters = np.split(ordered, np.flatnonzero(np.diff(ordered) > 0.5) + 1)
    centres = np.array([c.mean() for c in clusters])
    assert len(clusters) == 32
    assert centres[0] == pytest.approx(-30.67, abs=0.02) and centres[-1] == pytest.approx(10.67, abs=0.02)
    assert -30.7 <= ordered[0] and ordered[-1] <= 10.7
    np.testing.assert_allclose(np.diff(centres), 41.34 / 31, atol=0.01)
    # The ring field is the beam index counted from the lowest beam.
    nearest = np.argmin(np.abs(elevation[:, None] - centres[None]), axis=1)
    np.testing.assert_array_equal(nearest, returns.ring)


def test_points_lie_on_what_they_hit(scene):
    world, rig, returns = scene
    t = SWEEP / CONFIG.lidar.rate_hz
    pts = transform_points(world.ego_pose(t) @ rig.T_base_lidar, returns.points.astype(np.float64))
    ground = returns.instance == GROUND_ID
    assert ground.sum() > 5000
    np.testing.assert_allclose(pts[ground, 2], world.terrain.height(pts[ground, 0], pts[ground, 1]), atol=0.12)
    boxes = world.boxes_at(t, include_ego=True)
    row_of = {int(k): i for i, k in enumerate(boxes.index)}
    hit_obj = returns.instance[returns.instance >= 0]
    assert EGO_INDEX in hit_obj and len(np.unique(hit_obj)) > 30
    rows = np.array([row_of[int(k)] for k in hit_obj])
    rel = pts[returns.instance >= 0, :3] - boxes.centre[rows]
    c, s = np.cos(boxes.yaw[rows]), np.sin(boxes.yaw[rows])
    local = np.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1], rel[:, 2]], axis=1)
    outside = np.abs(local) - boxes.size[rows] / 2
    # On the surface: on one face (|gap| small), within the others, up to the 2 cm range noise.
    assert np.all(outside.max(axis=1) < 0.12)
    assert np.all(np.abs(outside.max(axis=1)) < 0.12)


def test_ground_truth_boxes_own_what_the_lidar_hit_on_them(scene):
    # Range noise puts about half of an object's returns just outside its exact box; the evaluation's margin
    # (eval.box_margin_m) gives them back to their object without taking the ground around it.
    world, rig, returns = scene
    t = SWEEP / CONFIG.lidar.rate_hz
    pts = transform_points(world.ego_pose(t) @ rig.T_base_lidar, returns.points.astype(np.float64))
    boxes = world.boxes_at(t, include_ego=False)
    T = np.stack([se3(yaw_to_rotation(yaw), centre) for yaw, centre in zip(boxes.yaw, boxes.centre)])
    keep = returns.instance != EGO_INDEX
    pts, instance = pts[keep], returns.instance[keep]
    on_object = instance >= 0

    def owned(margin):
        own = points_in_boxes(pts, T, boxes.size, margin=margin)
        right = on_object & (own >= 0) & (boxes.index[np.maximum(own, 0)] == instance)
        return right.sum() / on_object.sum(), ((~on_object) & (own >= 0)).sum() / on_object.sum()

    exact_right, _ = owned(0.0)
    right, wrong = owned(EvalConfig().box_margin_m)
    assert exact_right < 0.6
    assert right > 0.98 and wrong < 0.002


def test_sweep_noise_is_seeded_per_sweep(scene):
    world, rig, returns = scene
    again = cast_sweep(world, rig, SWEEP)
    np.testing.assert_array_equal(again.points, returns.points)
    other = cast_sweep(world, rig, SWEEP + 1)
    assert len(other.points) != len(returns.points) or not np.array_equal(other.points, returns.points)


def test_intrinsics_follow_resolution_and_fov():
    K = intrinsics(math.radians(90.0), (800, 450))
    assert K[0, 0] == pytest.approx(400.0) and K[1, 1] == pytest.approx(400.0)
    assert (K[0, 2], K[1, 2]) == (399.5, 224.5)
    big = intrinsics(math.radians(90.0), (1600, 900))
    assert big[0, 0] == pytest.approx(2 * K[0, 0])
    cal = calibration(CONFIG.cameras[3], (1600, 900))
    assert (cal.camera, cal.frame_id) == ("cam_back", "cam_back_optical_frame") and (cal.width, cal.height) == (1600, 900)
    assert 2 * math.degrees(math.atan(800 / cal.K[0, 0])) == pytest.approx(110.0)
    np.testing.assert_array_equal(cal.P[:, :3], cal.K)
    with pytest.raises(ValueError, match="fov"):
        intrinsics(4.0, (800, 450))


def test_optical_frame_convention():
    front = CONFIG.cameras[0].T_base_optical()
    np.testing.assert_allclose(front[:3, 2], [1.0, 0.0, 0.0], atol=1e-12)  # z forward
    np.testing.assert_allclose(front[:3, 0], [0.0, -1.0, 0.0], atol=1e-12)  # x right
    np.testing.assert_allclose(front[:3, 1], [0.0, 0.0, -1.0], atol=1e-12)  # y down


@pytest.mark.parametrize("camera", ["cam_front", "cam_back", "cam_front_left"])
def test_lidar_point_projects_onto_the_object_it_hit(scene, camera):
    world, rig, returns = scene
    t = SWEEP / CONFIG.lidar.rate_hz
    cam = rig.cameras[camera]
    render = cam.render(world, t)
    assert render.image.shape == (270, 480, 3) and render.image.dtype == np.uint8
    assert {GROUND_ID, NO_HIT_ID} <= set(np.unique(render.instance).tolist())
    T_cam_lidar = invert_se3(cam.T_base_cam) @ rig.T_base_lidar
    uv, depth = project_points(cam.K, T_cam_lidar, returns.points)
    on_object = (returns.instance >= 0) & (returns.instance != EGO_INDEX)
    ok = on_object & np.isfinite(uv[:, 0]) & (depth > 1.0)
    u = np.round(uv[ok, 0]).astype(np.int64)
    v = np.round(uv[ok, 1]).astype(np.int64)
    inside = (u >= 0) & (u < 480) & (v >= 0) & (v < 270)
    u, v, hit, z = u[inside], v[inside], returns.instance[ok][inside], depth[ok][inside]
    # The camera sits elsewhere than the LiDAR: skip points that something nearer hides from the camera.
    seen = render.depth[v, u] > z - 0.3
    assert seen.sum() > 300
    match = render.instance[v, u][seen] == hit[seen]
    assert match.mean() > 0.95, match.mean()
    # Rounding to the pixel centre moves the depth along faces seen at grazing angles: compare in quantiles.
    err = np.abs(render.depth[v, u][seen][match] - z[seen][match])
    assert np.median(err) < 0.05, np.median(err)  # 2 cm range noise
    assert np.quantile(err / z[seen][match], 0.95) < 0.01


def test_textures_give_optical_flow_that_matches_ego_motion(scene):
    """DIS flow between two frames of a camera follows the flow the ego motion induces on static surfaces."""
    import cv2

    world, rig, _ = scene
    cam = rig.cameras["cam_front"]
    t0, t1 = 2.0, 2.0 + 1 / 12
    a, b = cam.render(world, t0), cam.render(world, t1)
    dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
    flow = dis.calc(cv2.cvtColor(a.image, cv2.COLOR_RGB2GRAY), cv2.cvtColor(b.image, cv2.COLOR_RGB2GRAY), None)
    v, u = np.mgrid[0:270, 0:480]
    static = np.isin(a.instance, world.static.index) | (a.instance == GROUND_ID)
    static &= np.isfinite(a.depth) & (a.depth < 60.0)
    pix = np.stack([u[static], v[static], np.ones(static.sum())], axis=1).astype(np.float64)
    cam_pts = (pix @ np.linalg.inv(cam.K).T) * a.depth[static][:, None]
    T_cam1_cam0 = invert_se3(world.ego_pose(t1) @ cam.T_base_cam) @ world.ego_pose(t0) @ cam.T_base_cam
    uv1, _ = project_points(cam.K, T_cam1_cam0, cam_pts)
    ego_flow = uv1 - pix[:, :2]
    assert np.median(np.linalg.norm(ego_flow, axis=1)) > 1.0  # the ego moves: there is flow to find
    trackable = np.linalg.norm(ego_flow, axis=1) < 30.0  # DIS's reach; the near ground moves farther
    assert trackable.sum() > 10_000
    error = np.linalg.norm(flow[static][trackable] - ego_flow[trackable], axis=1)
    assert np.median(error) < 0.6, np.median(error)
