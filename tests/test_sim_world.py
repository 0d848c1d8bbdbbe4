"""The simulated world: determinism per seed, motion consistency, density of the evaluation's speed groups, config."""

import dataclasses
import math

import numpy as np
import pytest

from selfsup_motion_ros.config import load_config
from selfsup_motion_ros.sim.config import CameraConfig, EgoConfig, LidarConfig, Mount, SimConfig, parse_resolution
from selfsup_motion_ros.sim.layout import generate_world
from selfsup_motion_ros.sim.motion import Path, SpeedPhase, integrate_speed
from selfsup_motion_ros.sim.roads import ASPHALT, SIDEWALK, WHITE_PAINT, YELLOW_PAINT, RoadLattice

CONFIG = SimConfig()


@pytest.fixture(scope="module")
def world20():
    return generate_world(CONFIG, seed=11, duration_s=20.0)


def test_same_seed_same_world_other_seed_differs():
    a = generate_world(CONFIG, seed=5, duration_s=3.0)
    b = generate_world(CONFIG, seed=5, duration_s=3.0)
    c = generate_world(CONFIG, seed=6, duration_s=3.0)
    assert a.instance_id == b.instance_id
    for name in ("centre", "yaw", "size"):
        np.testing.assert_array_equal(getattr(a.static, name), getattr(b.static, name))
    np.testing.assert_array_equal(a.actors[0], b.actors[0])
    np.testing.assert_array_equal(a.ego_pose(2.0), b.ego_pose(2.0))
    assert not np.allclose(a.ego_pose(2.0), c.ego_pose(2.0))


def test_box_set_poses_sizes_and_velocities_match_the_boxes(world20):
    from selfsup_motion_ros.core.geometry import se3, yaw_to_rotation

    t = 7.3
    boxes = world20.boxes_at(t, include_ego=False)
    row = {world20.instance_id[int(k)]: i for i, k in enumerate(boxes.index)}
    ego_xy, _, _ = world20.ego_state(t)
    reported = world20.box_set(t, stamp_ns=0).boxes
    assert len(reported) > 50
    for b in reported:
        i = row[b.instance_id]
        np.testing.assert_allclose(b.T_frame_box, se3(yaw_to_rotation(float(boxes.yaw[i])), boxes.centre[i]),
                                   atol=1e-12)
        np.testing.assert_array_equal(b.size, boxes.size[i])
        np.testing.assert_array_equal(b.velocity, boxes.velocity[i])
        assert np.linalg.norm(boxes.centre[i, :2] - ego_xy) < 80.0
    near = np.linalg.norm(boxes.centre[:, :2] - ego_xy, axis=1) < 80.0
    annotated = [i for i in np.flatnonzero(near) if world20.category[int(boxes.index[i])]]
    assert len(reported) == len(annotated)


def test_moving_box_velocity_matches_its_pose_difference(world20):
    dt = 0.05
    now, later = world20.boxes_at(10.0, include_ego=False), world20.boxes_at(10.0 + dt, include_ego=False)
    np.testing.assert_array_equal(now.index, later.index)
    speed = np.linalg.norm(now.velocity[:, :2], axis=1)
    moving = speed > 1.0
    assert moving.sum() >= 10
    finite_diff = (later.centre[moving] - now.centre[moving]) / dt
    # Mean velocity over 50 ms vs the instantaneous one: differ only by acceleration (<= 3.5 m/s^2) and turning.
    np.testing.assert_allclose(finite_diff[:, :2], now.velocity[moving, :2], atol=0.25)
    static = world20.static
    assert np.all(static.velocity == 0)


def test_box_set_velocity_and_categories(world20):
    boxes = world20.box_set(12.0, stamp_ns=123)
    assert boxes.frame_id == "map" and boxes.stamp_ns == 123 and len(boxes.boxes) > 50
    cats = {b.category for b in boxes.boxes}
    assert {"vehicle.car", "human.pedestrian.adult", "vehicle.bicycle"} <= cats
    assert "" not in cats
    assert all(b.category.split(".")[0] in ("vehicle", "human", "movable_object", "static_object") for b in boxes.boxes)
    ids = [b.instance_id for b in boxes.boxes]
    assert len(ids) == len(set(ids))
    later = {b.instance_id: b for b in world20.box_set(12.5, stamp_ns=0).boxes}
    persistent = [b for b in boxes.boxes if b.instance_id in later]
    assert len(persistent) > 0.8 * len(boxes.boxes)


def test_speed_groups_are_well_populated_near_the_ego(world20):
    """Within 32 m of the ego: many static boxes, slow (< 5 m/s) and fast (>= 5 m/s) movers over the scene."""
    static, slow, fast = set(), set(), set()
    for t in np.arange(0.0, 20.0, 1.0):
        ego_xy, _, _ = world20.ego_state(float(t))
        for box in world20.box_set(float(t), stamp_ns=0).boxes:
            if np.max(np.abs(box.T_frame_box[:2, 3] - ego_xy)) > 32.0:
                continue
            speed = np.linalg.norm(box.velocity[:2])
            (static if speed < 0.01 else slow if speed < 5.0 else fast).add(box.instance_id)
    assert len(static) >= 60 and len(slow) >= 15 and len(fast) >= 10, (len(static), len(slow), len(fast))


def test_ego_speed_profile_stays_in_range(world20):
    speed = world20.ego[2]
    assert speed.min() >= 0.0 and speed.max() <= CONFIG.ego.max_speed + 1e-9
    stops = [generate_world(CONFIG, seed=s, duration_s=20.0).ego[2].min() for s in range(6)]
    assert min(stops) < 0.1, f"no stop-and-go in six scenes: min speeds {stops}"


def test_ego_pose_is_on_the_ground_and_upright(world20):
    T = world20.ego_pose(7.3)
    np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)
    assert T[2, 3] == pytest.approx(float(world20.terrain.height(T[0, 3], T[1, 3])))
    assert T[2, 2] > math.cos(math.radians(5))  # gentle slope


def test_time_outside_scene_is_rejected(world20):
    with pytest.raises(ValueError, match="outside the scene"):
        world20.boxes_at(25.0, include_ego=False)


def test_speed_profile_ramps_with_limits():
    times = np.arange(0.0, 6.0 + 1e-9, 0.01)
    speed, s = integrate_speed(times, v0=0.0, phases=[SpeedPhase(0.0, 10.0), SpeedPhase(4.0, 0.0)],
                               accel=2.0, decel=5.0)
    assert speed[np.searchsorted(times, 3.0)] == pytest.approx(6.0, abs=0.03)  # 2 m/s^2 for 3 s
    assert speed[np.searchsorted(times, 5.0)] == pytest.approx(3.0, abs=0.1)  # 8 m/s at t=4, braking 5 m/s^2
    assert speed[np.searchsorted(times, 5.7)] == 0.0
    assert np.all(np.diff(s) >= 0)
    with pytest.raises(ValueError, match="accel"):
        integrate_speed(times, v0=0.0, phases=[], accel=0.0, decel=1.0)


def test_path_resamples_and_extends_straight():
    path = Path.from_polyline(np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]]))
    assert path.length == pytest.approx(20.0)
    xy, heading = path.at(np.array([5.0, 25.0]))
    np.testing.assert_allclose(xy[0], [5.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(xy[1], [10.0, 15.0], atol=1e-9)
    assert heading[1] == pytest.approx(math.pi / 2)
    with pytest.raises(ValueError, match="polyline"):
        Path.from_polyline(np.zeros((1, 2)))


def test_ground_surface_kinds():
    roads = RoadLattice.from_config(CONFIG.world)
    assert roads.curb == pytest.approx(11.0)
    x = np.array([45.0, 45.0, 45.0, 45.0, 45.0])
    y = np.array([-1.5, -0.15, -7.0, -13.0, 2.0])
    kinds = roads.surface_exact(x, y)
    assert kinds.tolist() == [ASPHALT, YELLOW_PAINT, WHITE_PAINT, SIDEWALK, ASPHALT]
    np.testing.assert_array_equal(roads.surface(x + 90.0, y + 180.0), kinds)  # periodic lattice, raster lookup


def test_route_turns_on_the_lattice():
    roads = RoadLattice.from_config(CONFIG.world)
    rng = np.random.default_rng(0)
    path = roads.route(start=np.array([10.0, -1.75]), direction=np.array([1.0, 0.0]), offset=1.75, length=400.0,
                       rng=rng, turn_probability=1.0)
    # Every vertex lies on a lane line 1.75 m right of a centre line, or on a turning arc inside an intersection.
    ox = np.abs(path.xy[:, 0] - np.round(path.xy[:, 0] / 90.0) * 90.0)
    oy = np.abs(path.xy[:, 1] - np.round(path.xy[:, 1] / 90.0) * 90.0)
    on_lane = np.isclose(ox, 1.75, atol=1e-6) | np.isclose(oy, 1.75, atol=1e-6)
    in_junction = (ox < 11.0) & (oy < 11.0)
    assert np.all(on_lane | in_junction)
    assert np.ptp(np.mod(path.heading, 2 * np.pi)) > 1.0  # it turned
    with pytest.raises(ValueError, match="direction"):
        roads.route(start=np.zeros(2), direction=np.array([0.6, 0.8]), offset=1.75, length=10.0, rng=rng,
                    turn_probability=0.0)


def test_config_defaults_yaml_and_errors():
    assert load_config("config/sim.yaml").sim == SimConfig()
    assert parse_resolution("1600x900") == (1600, 900)
    with pytest.raises(ValueError, match="WIDTHxHEIGHT"):
        parse_resolution("800*450")
    with pytest.raises(ValueError, match="resolution"):
        SimConfig(resolution=(8, 8))
    with pytest.raises(ValueError, match="fov"):
        CameraConfig(name="c", mount=Mount(), fov=4.0)
    with pytest.raises(ValueError, match="elevations"):
        LidarConfig(elevation_min=0.2, elevation_max=0.1)
    with pytest.raises(ValueError, match="duplicate"):
        cam = CONFIG.cameras[0]
        SimConfig(cameras=(cam, dataclasses.replace(cam)))
    with pytest.raises(ValueError, match="cruise_min"):
        EgoConfig(cruise_min=20.0, max_speed=15.0)
    with pytest.raises(ValueError, match="seed"):
        generate_world(CONFIG, seed=-1, duration_s=1.0)
    with pytest.raises(ValueError, match="duration"):
        generate_world(CONFIG, seed=1, duration_s=0.0)


def test_world_without_actors_renders_and_casts():
    from selfsup_motion_ros.sim.rig import Rig
    from selfsup_motion_ros.sim.scene import cast_sweep

    empty = dataclasses.replace(CONFIG, resolution=(64, 36), world=dataclasses.replace(
        CONFIG.world, cars=0, trucks=0, cyclists=0, pedestrians=0))
    world = generate_world(empty, seed=3, duration_s=1.0)
    assert world.actor_size.shape == (0, 3) and world.actors[0].shape[1] == 0
    assert all(b.velocity.tolist() == [0.0, 0.0, 0.0] for b in world.box_set(0.5, stamp_ns=0).boxes)
    rig = Rig(empty)
    assert len(cast_sweep(world, rig, 3).points) > 10_000
    assert rig.cameras["cam_front"].render(world, 0.5).image.shape == (36, 64, 3)


@pytest.mark.parametrize("preset, actor_max, ego_range", [("highway", 36.0, (22.0, 30.0)),
                                                          ("urban-slow", 11.0, (0.0, 9.0))])
def test_traffic_presets_set_the_actor_and_ego_speeds(preset, actor_max, ego_range):
    config = load_config(presets=[preset]).sim
    world = generate_world(config, seed=3, duration_s=10.0)
    actor_speed, ego_speed = world.actors[2], world.ego[2]
    assert actor_speed.max() <= actor_max + 1e-6
    assert ego_range[0] - 1e-6 <= ego_speed.min() and ego_speed.max() <= ego_range[1] + 1e-6
    if preset == "highway":  # most actors at motorway speed (some stop, crawl or stand, as in any mix)
        assert np.median(actor_speed.max(axis=0)) > 20.0
    else:
        assert np.median(actor_speed.max(axis=0)) < 5.0  # pedestrians and cyclists dominate


def test_actor_speed_ranges_are_checked():
    from selfsup_motion_ros.sim.config import WorldConfig

    assert WorldConfig(car_speed=[4, 8]).car_speed == (4.0, 8.0)
    with pytest.raises(ValueError, match=r"sim.world.car_speed must be \(min, max\) with 0 < min <= max"):
        WorldConfig(car_speed=(8.0, 4.0))
    with pytest.raises(ValueError, match="sim.world.pedestrian_speed"):
        WorldConfig(pedestrian_speed=(0.0, 1.0))
