"""``rig-check``: the rig read from a bag (mounts from /tf_static, sizes from CameraInfo, rates and clock offsets from
the stamps) and what a config does with it."""

from __future__ import annotations

import numpy as np
import pytest

from selfsup_motion_ros.cli import main as cli
from selfsup_motion_ros.config import load_config
from selfsup_motion_ros.core.geometry import se3, yaw_to_rotation
from selfsup_motion_ros.core.pose_buffer import StampedTransform
from selfsup_motion_ros.core.topics import TopicsConfig
from selfsup_motion_ros.core.types import Sweep
from selfsup_motion_ros.data.bag import BagWriter
from selfsup_motion_ros.data.rig import format_rig_report, inspect_rig

T0 = 1_700_000_000_000_000_000


def test_the_simulated_rig_is_read_back_from_its_bag(synthetic_bag):
    config = load_config()
    report = inspect_rig(synthetic_bag, config, seconds=10.0)
    assert report.problems == [] and 2.9 <= report.seconds_read <= 3.1
    (lidar,) = report.lidars
    assert (lidar.topic, lidar.frame_id, lidar.beams) == ("/lidar_top", "lidar_top", config.sim.lidar.beams)
    assert lidar.rate_hz == pytest.approx(config.sim.lidar.rate_hz, rel=1e-3)
    assert lidar.mount.translation == pytest.approx(config.sim.lidar.mount.translation, abs=1e-6)
    assert lidar.mount.rpy_deg[2] == pytest.approx(-90.0, abs=1e-6)  # nuScenes' LiDAR: x to the right
    assert sorted(c.camera for c in report.cameras) == sorted(c.name for c in config.topics.cameras)
    for camera in report.cameras:
        assert camera.size == (320, 180) and camera.configured and camera.transport == "compressed"
        assert camera.rate_hz == pytest.approx(config.sim.camera_rate_hz, rel=1e-3)
        assert abs(camera.offset_to_sweep_ms) <= 25.0  # the nearest of sweeps 50 ms apart
    front = next(c for c in report.cameras if c.camera == "cam_front")
    assert front.viewing_yaw_deg == pytest.approx(0.0, abs=1e-6) and front.mount.translation[2] > 1.0
    (pose,) = report.poses
    assert (pose.parent, pose.child, pose.pose_after_sweep_ms) == ("map", "base_link", 0.0)
    text = format_rig_report(report)
    assert "6 of 6 configured found" in text and "1.84 m above base_link" in text


def test_a_rig_with_more_flow_pixels_than_a_sweep_takes_is_said_to_be_shrunk(synthetic_bag):
    plain = inspect_rig(synthetic_bag, load_config(), seconds=1.0)
    assert not any("shrunk" in f for f in plain.findings)
    # six 320 x 180 cameras: flows of 160 x 90, 86,400 px a sweep
    report = inspect_rig(synthetic_bag, load_config(overrides={"labels": {"flow": {"max_sweep_pixels": 50_000}}}),
                         seconds=1.0)
    assert any("more than labels.flow.max_sweep_pixels 50,000 px a sweep" in f and "shrunk by 2" in f
               for f in report.findings)
    front = next(f for f in report.findings if f.startswith("camera cam_front:"))
    assert "optical flow at 80x45" in front and "images shrunk by 2" in front


def _write_rig(path, *, tf_after_sweep_ms: int, lidar_yaw: float) -> None:
    """2 s of a 10 Hz LiDAR ("velodyne", 1.2 m up, turned by ``lidar_yaw``) whose /tf comes ``tf_after_sweep_ms``
    after each sweep; no cameras."""
    rng = np.random.default_rng(0)
    with BagWriter(path, topics=TopicsConfig(lidar="points")) as bag:
        bag.write_static_transforms({"velodyne": se3(yaw_to_rotation(lidar_yaw), [1.0, 0.0, 1.2])}, stamp_ns=T0)
        for i in range(20):
            t = T0 + i * 100_000_000
            points = np.c_[rng.uniform(-20, 20, (500, 2)), rng.uniform(-1.5, 0.5, (500, 1)), np.ones((500, 1))]
            bag.write_sweep(Sweep(t, "velodyne", points.astype(np.float32)))
            # A TFMessage is logged at its first transform's stamp: a marker edge puts it later than its pose.
            bag.write_transforms([StampedTransform("map", "logged_at", t + tf_after_sweep_ms * 1_000_000, np.eye(4)),
                                  StampedTransform("map", "base_link", t, se3(translation=[0.5 * i, 0.0, 0.0]))])


def test_another_rig_late_poses_and_what_the_config_lacks(tmp_path):
    bag = tmp_path / "rig"
    _write_rig(bag, tf_after_sweep_ms=40, lidar_yaw=np.pi / 2)
    config = load_config(overrides={"topics": {"lidar": "points"}})
    report = inspect_rig(bag, config)
    (lidar,) = report.lidars
    assert lidar.rate_hz == pytest.approx(10.0) and lidar.points == 500 and lidar.beams is None
    assert lidar.mount.translation == pytest.approx((1.0, 0.0, 1.2)) and lidar.mount.rpy_deg[2] == pytest.approx(90.0)
    pose = next(p for p in report.poses if p.child == "base_link")
    assert pose.pose_after_sweep_ms == pytest.approx(40.0) and pose.offset_to_sweep_ms == pytest.approx(0.0)
    # No camera of the config is in the bag: the labeler cannot make pseudo labels; it is said, and names them.
    assert any("none of the configured cameras" in p for p in report.problems)
    assert any("written 40 ms after their sweeps" in f for f in report.findings)
    # A loss frame 0.25 s ahead falls 50 ms from every sweep of a 10 Hz LiDAR, beyond the 30 ms tolerance.
    odd = inspect_rig(bag, load_config(overrides={"topics": {"lidar": "points"},
                                                  "labels": {"window": {"frame_offsets": [0.0, 0.25]}}}))
    assert any("frame_offsets" in p and "0.25" in p for p in odd.problems)
    # The default topics: the LiDAR is not found; the CLI says so and exits 1.
    default = inspect_rig(bag, load_config())
    assert any("topics.lidar lidar_top" in p or "/lidar_top is not in the bag" in p for p in default.problems)
    assert cli(["rig-check", str(bag)]) == 1


def test_rig_check_command_and_bad_input(synthetic_bag, tmp_path, capsys):
    assert cli(["rig-check", str(synthetic_bag), "--seconds", "1"]) == 0
    assert "what the config does with it:" in capsys.readouterr().out
    assert cli(["rig-check", str(synthetic_bag), "--json"]) == 0
    assert '"lidars"' in capsys.readouterr().out
    assert cli(["rig-check", str(synthetic_bag), "--seconds", "0"]) != 0
    assert cli(["rig-check", str(tmp_path / "nothing")]) != 0
