"""The scene stream: order, rates, camera stamps off the LiDAR's, determinism (also across worker processes), the
simulate command writing a bag, and the snapshot picture."""

import argparse
import dataclasses
from collections import Counter

import cv2
import numpy as np
import pytest

from selfsup_motion_ros.core.types import BoxSet, CameraCalibration, CameraFrame, Sweep
from selfsup_motion_ros.data.bag import read_bag
from selfsup_motion_ros.sim.config import SimConfig
from selfsup_motion_ros.core.types import NS_PER_S
from selfsup_motion_ros.sim.rig import LIDAR, Rig
from selfsup_motion_ros.sim.scene import EgoPose, StaticTransforms, scene_size, simulate_scene
from selfsup_motion_ros.sim.snapshot import scene_snapshot, write_png

SMALL = dataclasses.replace(SimConfig(), resolution=(160, 90))


@pytest.fixture(scope="module")
def events():
    return list(simulate_scene(SMALL, seed=4, duration_s=1.0))


def _sensor_data(events):
    return [e.data for e in events if isinstance(e.data, (Sweep, CameraFrame))]


def test_stream_order_kinds_and_counts(events):
    assert isinstance(events[0].data, StaticTransforms)
    assert set(events[0].data.extrinsics) == {"lidar_top", *(f"{c.name}_optical_frame" for c in SMALL.cameras)}
    stamps = [e.stamp_ns for e in events]
    assert stamps == sorted(stamps)
    kinds = Counter(type(e.data).__name__ for e in events)
    assert kinds["Sweep"] == kinds["BoxSet"] == 20
    assert kinds["CameraFrame"] == kinds["CameraCalibration"] == 6 * 12
    assert kinds["EgoPose"] == 20 + 72
    assert scene_size(SMALL, 1.0) == 92
    for i, e in enumerate(events):
        if isinstance(e.data, (Sweep, CameraCalibration)):
            pose = events[i - 1].data
            assert isinstance(pose, EgoPose) and pose.stamp_ns == e.stamp_ns
    sweep = next(e.data for e in events if isinstance(e.data, Sweep))
    assert sweep.frame_id == "lidar_top" and sweep.ring is not None
    frame = next(e.data for e in events if isinstance(e.data, CameraFrame))
    assert frame.image.shape == (90, 160, 3) and frame.frame_id == f"{frame.camera}_optical_frame"
    boxes = next(e.data for e in events if isinstance(e.data, BoxSet))
    assert boxes.frame_id == "map" and boxes.boxes


def test_camera_stamps_are_not_aligned_with_lidar_stamps():
    schedule = Rig(SimConfig()).schedule(20.0)
    lidar = np.array([s.stamp_ns for s in schedule if s.sensor == LIDAR])
    cams = np.array([s.stamp_ns for s in schedule if s.sensor != LIDAR])
    assert len(lidar) == 400 and len(cams) == 6 * 240
    gap = np.abs(cams[:, None] - lidar[None, :]).min(axis=1)
    assert gap.min() >= 3 * NS_PER_S // 1000, gap.min()  # every camera frame >= 3 ms from every sweep
    np.testing.assert_allclose(np.diff(lidar), NS_PER_S / 20, atol=1)
    front = np.array([s.stamp_ns for s in schedule if s.sensor == "cam_front"])
    np.testing.assert_allclose(np.diff(front), NS_PER_S / 12, atol=1)
    phases = {s.sensor: s.stamp_ns for s in reversed(schedule) if s.sensor != LIDAR}
    assert len(set(phases.values())) == 6  # each camera has its own phase
    with pytest.raises(ValueError, match="duration"):
        Rig(SimConfig()).schedule(0.0)


def test_same_seed_same_stream_different_seed_differs(events):
    again = list(simulate_scene(SMALL, seed=4, duration_s=1.0))
    other = list(simulate_scene(SMALL, seed=5, duration_s=1.0))
    a, b, c = _sensor_data(events), _sensor_data(again), _sensor_data(other)
    assert len(a) == len(b) == len(c)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.points if isinstance(x, Sweep) else x.image,
                                      y.points if isinstance(y, Sweep) else y.image)
    first_sweep = [d for d in c if isinstance(d, Sweep)][0]
    assert first_sweep.points.shape != b[0].points.shape or not np.array_equal(first_sweep.points, b[0].points)


def test_workers_give_the_same_stream():
    one = _sensor_data(simulate_scene(SMALL, seed=8, duration_s=0.25, workers=1))
    two = _sensor_data(simulate_scene(SMALL, seed=8, duration_s=0.25, workers=2))
    assert len(one) == len(two) > 0
    for x, y in zip(one, two):
        assert type(x) is type(y) and x.stamp_ns == y.stamp_ns
        np.testing.assert_array_equal(x.points if isinstance(x, Sweep) else x.image,
                                      y.points if isinstance(y, Sweep) else y.image)
    with pytest.raises(ValueError, match="workers"):
        next(simulate_scene(SMALL, seed=8, duration_s=0.25, workers=0))


def test_simulate_command_writes_a_readable_bag(tmp_path):
    from selfsup_motion_ros.commands import simulate

    out = tmp_path / "scene"
    snap = tmp_path / "snap.png"
    args = argparse.Namespace(seed=3, duration=0.3, out=str(out), storage="sqlite3", resolution="160x90",
                              config="config/sim.yaml", workers=1, snapshot=str(snap), preset=[])
    assert simulate.run(args) == 0
    counts = Counter()
    for msg in read_bag(out):
        counts[msg.topic] += 1
        if msg.topic == "/lidar_top":
            assert msg.data.points.shape[1] == 4 and msg.data.ring is not None
        if msg.topic == "/cam_front/image_rect_compressed":
            assert msg.data.image.shape == (90, 160, 3)
    assert counts["/lidar_top"] == counts["/ground_truth/objects"] == 6
    assert counts["/cam_front/image_rect_compressed"] == counts["/cam_front/camera_info"] == 4
    frames = sum(n for topic, n in counts.items() if topic.endswith("image_rect_compressed"))
    assert counts["/tf_static"] == 1 and counts["/tf"] == 6 + frames and frames == scene_size(SMALL, 0.3) - 6
    picture = cv2.imread(str(snap))
    assert picture is not None and picture.shape[1] > picture.shape[0] > 200
    assert simulate.run(args) == 2  # the bag exists now: refused with a message, not overwritten


def test_snapshot_picture_and_bad_path(tmp_path):
    image = scene_snapshot(SMALL, seed=2, duration_s=1.0, t=0.5)
    assert image.dtype == np.uint8 and image.ndim == 3 and image.shape[1] > 2 * image.shape[0]
    assert image.std() > 20  # not blank
    assert write_png(tmp_path / "a.png", image).is_file()
    with pytest.raises(ValueError, match="png"):
        write_png(tmp_path / "a.jpg", image)


@pytest.mark.timeout(300)
def test_a_rig_preset_makes_a_bag_of_that_rig(tmp_path):
    """``simulate --preset rig-b``: another LiDAR (frame, topic, rate) and other cameras (names, topics, size)."""
    from selfsup_motion_ros.cli import main as cli
    from selfsup_motion_ros.data.playback import recorded_topics

    bag = tmp_path / "rig-b"
    assert cli(["simulate", "--seed", "3", "--duration", "1.0", "--out", str(bag), "--preset", "rig-b",
                "--resolution", "320x180"]) == 0
    topics = recorded_topics(bag)
    assert {"/points", "/camera_front/image_raw/compressed", "/camera_left/camera_info",
            "/camera_right/camera_info"} <= set(topics)
    assert not any(t.startswith("/cam_") or t == "/lidar_top" for t in topics)
    sweeps = [m.data for m in read_bag(bag, ["/points"])]
    assert len(sweeps) == 10 and all(s.frame_id == "velodyne" for s in sweeps)  # 10 Hz for 1 s
    infos = [m.data for m in read_bag(bag, ["/camera_left/camera_info"])]
    assert len(infos) == 10 and (infos[0].width, infos[0].height) == (320, 180)


@pytest.mark.timeout(300)
def test_the_bumper_rig_preset_sees_nothing_through_its_own_body(tmp_path):
    """``--preset rig-c``: a 32-beam LiDAR at 10 Hz low on the front bumper, whose body hides what lies behind it
    (a roof LiDAR sees over the body)."""
    from selfsup_motion_ros.cli import main as cli

    bag = tmp_path / "rig-c"
    assert cli(["simulate", "--seed", "3", "--duration", "1.0", "--out", str(bag), "--preset", "rig-c",
                "--resolution", "320x180"]) == 0
    sweeps = [m.data for m in read_bag(bag, ["/points"])]
    assert len(sweeps) == 10 and all(s.frame_id == "os_sensor" for s in sweeps)
    points = sweeps[0].points
    behind = (points[:, 0] < -1.0) & (np.abs(points[:, 1]) < 0.2 * -points[:, 0])
    ahead = (points[:, 0] > 1.0) & (np.abs(points[:, 1]) < 0.2 * points[:, 0])
    assert behind.sum() == 0 and ahead.sum() > 500, (behind.sum(), ahead.sum())
