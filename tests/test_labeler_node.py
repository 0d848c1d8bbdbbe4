"""The labeler node in a real rclpy graph: bad input (malformed or empty sweeps, images without or against their
camera info, /tf going back inside one message, a /tf gap, a looping stream, intensities its window format cannot
hold) is dropped and counted, the node keeps labelling, and every window it stores reads back finite."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from ros_rig import lidar_and_tf_publishers, reliable_qos
from sensor_msgs.msg import CameraInfo, CompressedImage

from selfsup_motion_ros.adapters.camera_info import calibration_to_camera_info
from selfsup_motion_ros.adapters.diagnostics import diagnostic_array_to_health
from selfsup_motion_ros.adapters.image import array_to_compressed_image
from selfsup_motion_ros.adapters.msg_types import rclpy_message_types
from selfsup_motion_ros.adapters.pointcloud2 import array_to_pointcloud2
from selfsup_motion_ros.adapters.transforms import transforms_to_tf_message
from selfsup_motion_ros.core.geometry import se3
from selfsup_motion_ros.core.health import WARN, Backoff
from selfsup_motion_ros.core.pose_buffer import StampedTransform
from selfsup_motion_ros.core.types import CameraCalibration
from selfsup_motion_ros.labels.window import LabelledWindow
from selfsup_motion_ros.nodes.labeler import LabelerNode
from selfsup_motion_ros.training.replay_buffer import ReplayBuffer

# Real rclpy graphs whose timing depends on the load of the (2-core) machine: a run that misses a deadline is
# retried, a real failure fails every try.
pytestmark = pytest.mark.flaky(reruns=2)

S = 1_000_000_000
T0 = 1_700_000_000 * S
CAMERA = {"name": "cam_front", "image_topic": "/cam_front/image_rect_compressed",
          "info_topic": "/cam_front/camera_info"}
CONFIG = {"grid": {"x_range": [-16.0, 16.0], "y_range": [-16.0, 16.0]}, "topics": {"cameras": [CAMERA]}}
CALIBRATION = CameraCalibration(camera="cam_front", frame_id="cam_front", width=64, height=48,
                                K=np.array([[40.0, 0.0, 32.0], [0.0, 40.0, 24.0], [0.0, 0.0, 1.0]]))
LIDAR_ON_BASE = se3(translation=[0.0, 0.0, 1.8])


def _points(i: int, *, intensity: float = 0.5) -> np.ndarray:
    """(2000, 4) float32 points around the ego in the LiDAR frame."""
    rng = np.random.default_rng(i)
    return np.c_[rng.uniform(-15.0, 15.0, (2000, 2)), rng.uniform(-3.0, -1.0, (2000, 1)),
                 np.full((2000, 1), intensity)].astype(np.float32)


class _Rig:
    """Publishes the labeler's inputs; records its /diagnostics."""

    def __init__(self, context) -> None:
        self.types = rclpy_message_types()
        self.node = Node("labeler_test_rig", context=context)
        self.lidar, self.tf, self.tf_static = lidar_and_tf_publishers(self.node, depth=100)
        self.image = self.node.create_publisher(CompressedImage, CAMERA["image_topic"], reliable_qos(100))
        self.info = self.node.create_publisher(CameraInfo, CAMERA["info_topic"], reliable_qos(100))
        self.diagnostics: list = []
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self.diagnostics.append, 10)

    def sweep(self, stamp_ns: int, points: np.ndarray) -> None:
        self.lidar.publish(array_to_pointcloud2(points, stamp_ns=stamp_ns, frame_id="lidar_top", types=self.types))

    def pose(self, stamp_ns: int, T_map_base: np.ndarray) -> None:
        self.tf.publish(transforms_to_tf_message([StampedTransform("map", "base_link", stamp_ns, T_map_base)],
                                                 types=self.types))

    def stream(self, steps: range, *, posed_until: int, y: float = 0.0, intensity: float = 0.5,
               taken: Callable[[], int] | None = None) -> None:
        """Sweeps at 20 Hz (step i at T0 + i / 20 s), the ego driving along x at 6 m/s; poses up to ``posed_until``.

        With ``taken`` (the sweeps the node has taken in; 0 while it has a backlog) each sweep waits for the node
        to take the one before: a node busy labelling on a loaded machine then loses none to its queue limits, which
        a test that counts windows needs."""
        for i in steps:
            stamp = T0 + i * S // 20
            if i <= posed_until:
                self.pose(stamp, se3(translation=[0.3 * i, y, 0.0]))
            before = taken() if taken is not None else 0
            self.sweep(stamp, _points(i, intensity=intensity))
            if taken is None:
                time.sleep(0.025)
            else:
                assert _wait(lambda: taken() > before, 30.0), f"sweep {i} not taken within 30 s"

    def labeler_health(self) -> list:
        return [h for m in list(self.diagnostics) for h in diagnostic_array_to_health(m)[1]
                if h.name == "selfsup_motion/labeler"]


def _wait(predicate, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while not predicate() and time.monotonic() < deadline:
        time.sleep(0.05)
    return predicate()


def _taken(labeler) -> int:
    """The sweeps the labeler has taken in, 0 while it has a backlog (``_Rig.stream``'s ``taken``)."""
    return 0 if labeler.queued_inputs else labeler.counts["sweeps_received"]


def _stored(path) -> list[LabelledWindow]:
    with ReplayBuffer(path, readonly=True) as buffer:
        return [LabelledWindow.from_bytes(buffer.get(m.seq).payload) for m in buffer.metadata_since(0)]


@pytest.fixture
def rig_and_labeler(ros_context, tmp_path, request):
    config_file = tmp_path / "labeler.yaml"
    config_file.write_text(yaml.safe_dump(CONFIG))
    labeler = LabelerNode(context=ros_context, config_file=str(config_file),
                          buffer_path=str(tmp_path / "replay.sqlite"), scene="test", diagnostics_period_s=0.2,
                          **getattr(request, "param", {}))
    rig = _Rig(ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(labeler)
    executor.add_node(rig.node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    assert _wait(lambda: all(p.get_subscription_count() >= 1 for p in (rig.lidar, rig.image, rig.info, rig.tf,
                                                                        rig.tf_static)), 20.0)
    rig.tf_static.publish(transforms_to_tf_message([StampedTransform("base_link", "lidar_top", 0, LIDAR_ON_BASE)],
                                                   types=rig.types))
    yield rig, labeler, tmp_path / "replay.sqlite"
    executor.shutdown()
    spinner.join(timeout=10.0)
    labeler.destroy_node()
    rig.node.destroy_node()


def test_malformed_input_is_dropped_and_counted(rig_and_labeler):
    rig, labeler, buffer_path = rig_and_labeler
    bad = array_to_pointcloud2(_points(0), stamp_ns=T0, frame_id="lidar_top", types=rig.types)
    bad.data = bad.data[:-5]  # length no longer width * point_step
    rig.lidar.publish(bad)
    rig.sweep(T0, np.zeros((0, 4), np.float32))
    rig.sweep(T0, np.full((10, 4), np.nan, np.float32))  # no valid point either
    image = np.zeros((48, 64, 3), np.uint8)
    rig.image.publish(array_to_compressed_image(image, stamp_ns=T0, frame_id="cam_front", types=rig.types))
    assert _wait(lambda: "camera_info_missing" in labeler.rejects.counts, 10.0)
    nan_info = calibration_to_camera_info(CALIBRATION, stamp_ns=T0, types=rig.types)
    nan_info.k[0] = float("nan")
    rig.info.publish(nan_info)
    assert _wait(lambda: "malformed_camera_info" in labeler.rejects.counts, 10.0)
    assert CAMERA["name"] not in labeler._calibrations  # a NaN focal length is never used
    rig.info.publish(calibration_to_camera_info(CALIBRATION, stamp_ns=T0, types=rig.types))
    assert _wait(lambda: CAMERA["name"] in labeler._calibrations, 10.0)
    small = np.zeros((24, 32, 3), np.uint8)  # half the size its camera info says
    rig.image.publish(array_to_compressed_image(small, stamp_ns=T0, frame_id="cam_front", types=rig.types))
    # One /tf message whose two samples of one edge go back in time.
    rig.pose(T0, np.eye(4))
    rig.tf.publish(transforms_to_tf_message([StampedTransform("map", "base_link", T0 + 20, np.eye(4)),
                                             StampedTransform("map", "base_link", T0 + 10, np.eye(4))],
                                            types=rig.types))
    expected = {"malformed_pointcloud2", "empty_sweep", "camera_info_missing", "malformed_camera_info", "bad_image",
                "inconsistent_tf"}
    assert _wait(lambda: expected <= set(labeler.rejects.counts), 10.0), labeler.rejects.counts
    assert labeler.rejects.counts["empty_sweep"] == 2
    assert _wait(lambda: any(h.level == WARN and all(f"rejected.{k}" in h.values for k in expected)
                             for h in rig.labeler_health()), 5.0)
    assert labeler.worker.alive, "bad input ended the labelling worker"
    assert labeler.builder.stats.sweeps == 0 and labeler.builder.stats.camera_frames == 0
    assert _stored(buffer_path) == []


def test_tf_gap_and_time_jump_skip_windows_without_corrupting_any(rig_and_labeler):
    rig, labeler, buffer_path = rig_and_labeler
    rig.info.publish(calibration_to_camera_info(CALIBRATION, stamp_ns=T0, types=rig.types))
    # 3.6 s of sweeps with /tf stopping at 2.2 s: the window at 1.0 s is complete, the one at 1.5 s lacks the pose
    # of its +1.0 s frame (2.5 s) and is skipped once its sweeps have waited a second for /tf.
    rig.stream(range(73), posed_until=44, taken=lambda: _taken(labeler))
    assert _wait(lambda: labeler.builder.stats.skipped_missing_pose >= 1 and labeler.counts["windows_written"] >= 1,
                 60.0), str(labeler.health().values)
    assert labeler.counts["windows_written"] == 1 and labeler.gate.expired >= 1, labeler.health().values
    # The stream loops: stamps start again at T0, the ego now 5 m to the left.
    rig.stream(range(53), posed_until=53, y=5.0, taken=lambda: _taken(labeler))
    assert _wait(lambda: labeler.counts["windows_written"] >= 2, 60.0), str(labeler.health().values)
    assert labeler.gate.time_jumps == 1 and labeler.builder.stats.time_jumps == 1, labeler.health().values
    assert _wait(lambda: any(int(h.values["skipped_missing_pose"]) >= 1 and int(h.values["builder_time_jumps"]) == 1
                             for h in rig.labeler_health()), 5.0)

    first, second = _stored(buffer_path)
    for window in (first, second):
        assert window.stamp_ns == T0 + S
        assert window.frame_stamps_ns.tolist() == [T0 + S, T0 + S // 2, T0 + 3 * S // 2, T0 + 2 * S]
        assert window.input_stamps_ns.tolist() == [T0, T0 + S // 2, T0 + S]
        assert all(np.isfinite(p).all() and len(p) > 1000 for p in window.frame_points + window.input_points)
    # Each window was posed by its own loop's /tf: nothing from before the jump leaked into the second.
    np.testing.assert_allclose(first.frame_poses[:, 1, 3], 0.0)
    np.testing.assert_allclose(second.frame_poses[:, 1, 3], 5.0)
    np.testing.assert_allclose(second.frame_poses[:, 0, 3], [6.0, 3.0, 9.0, 12.0])


@pytest.mark.parametrize("rig_and_labeler", [{"label_passes": 1}], indirect=True)
def test_a_looping_replay_is_labelled_label_passes_times(rig_and_labeler):
    rig, labeler, buffer_path = rig_and_labeler
    rig.info.publish(calibration_to_camera_info(CALIBRATION, stamp_ns=T0, types=rig.types))

    rig.stream(range(53), posed_until=53, taken=lambda: _taken(labeler))
    assert _wait(lambda: labeler.counts["windows_written"] >= 1, 60.0), str(labeler.health().values)
    rig.stream(range(53), posed_until=53, y=5.0)  # the loop: its first input tells the worker, the rest is dropped
    assert _wait(lambda: labeler.counts["inputs_after_last_pass"] >= 50, 30.0), labeler.health().values
    assert labeler.gate.time_jumps == 1
    time.sleep(1.0)  # what the worker still had would be labelled by now
    stored = _stored(buffer_path)
    # The jump completes what the first pass allows (as at a bag's end); nothing of the second pass is labelled.
    assert labeler.counts["windows_written"] == len(stored) >= 1
    assert all(np.allclose(w.frame_poses[:, 1, 3], 0.0) for w in stored)


def test_high_intensities_are_stored_faithfully(rig_and_labeler):
    rig, labeler, buffer_path = rig_and_labeler
    rig.info.publish(calibration_to_camera_info(CALIBRATION, stamp_ns=T0, types=rig.types))
    # Raw 16-bit return strengths, past float16's range: the window keeps them exactly (float32 storage).
    rig.stream(range(53), posed_until=53, intensity=1e5)
    assert _wait(lambda: labeler.counts["windows_written"] >= 1, 30.0), str(labeler.health().values)
    windows = _stored(buffer_path)
    assert windows and all(np.all(p[:, 3] == np.float32(1e5)) for w in windows for p in w.frame_points)
    assert labeler.worker.alive


def _static_window(i: int) -> LabelledWindow:
    points = np.random.default_rng(i).uniform(-5.0, 5.0, (200, 4)).astype(np.float32)
    stamp, offsets, inputs = T0 + i * 500_000_000, np.array([0.0, -0.5, 0.5, 1.0]), np.array([-1.0, -0.5, 0.0])
    return LabelledWindow(stamp_ns=stamp, frame_offsets=offsets,
                          frame_stamps_ns=(stamp + offsets * 1e9).astype(np.int64), frame_points=[points] * 4,
                          frame_masks=[np.zeros(200, np.int8)] * 4, pieces=np.full(200, -1, np.int32),
                          frame_poses=np.stack([np.eye(4)] * 4), input_offsets=inputs,
                          input_stamps_ns=(stamp + inputs * 1e9).astype(np.int64), input_points=[points] * 3,
                          input_poses=np.stack([np.eye(4)] * 3))


def test_a_full_disk_keeps_windows_waiting_and_writes_them_when_space_returns(rig_and_labeler, monkeypatch):
    import sqlite3

    _, labeler, buffer_path = rig_and_labeler
    real_add = labeler.buffer.add

    def disk_full(*args, **kwargs):
        raise sqlite3.OperationalError("database or disk is full")

    monkeypatch.setattr(labeler.buffer, "add", disk_full)
    # A back-off no loaded machine outlasts between two lines; its end is then brought forward.
    monkeypatch.setattr(labeler, "_store_backoff", Backoff(initial_s=60.0, max_s=60.0))
    labeler._store([_static_window(0), _static_window(1)])
    health = labeler.health()
    assert labeler.counts["storage_errors"] == 1 and health.values["windows_unstored"] == "2"
    assert health.level == WARN and "replay buffer not writable" in health.message and "disk is full" in health.message
    monkeypatch.setattr(labeler.buffer, "add", real_add)
    labeler._store([])  # within the back-off: no retry yet
    assert labeler.health().values["windows_unstored"] == "2" and _stored(buffer_path) == []
    assert labeler._store_retry_at - time.monotonic() > 50.0  # the back-off the labeler chose
    labeler._store_retry_at = time.monotonic()  # ... is over
    labeler._store([_static_window(2)])
    assert [w.stamp_ns for w in _stored(buffer_path)] == [_static_window(i).stamp_ns for i in range(3)]
    assert labeler.health().values["windows_unstored"] == "0" and labeler.counts["windows_written"] == 3
    assert "not writable" not in labeler.health().message and labeler.worker.alive
