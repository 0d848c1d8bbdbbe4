"""Labeler node: LiDAR + cameras + poses in, labelled windows out into the replay buffer.

Callbacks convert and validate (bad input is dropped, counted and warned about, rate limited) and queue what they
got; one worker thread feeds the window builder in arrival order, labels what is ready and appends the windows to
the replay buffer, so labelling never blocks a subscription. It runs about one second behind the data, because a
window's labels need the frames up to t + 1.0 s. Skip policy: the builder's (oldest due windows dropped first when
labelling falls behind), and input older than ``queue_seconds`` is dropped before it reaches the builder.

Sensor data waits for its pose in the builder's gate (``WindowBuilder.pose_gate``, a tf2 message filter): a sweep or
image goes to the builder once /tf covers its stamp, or after ``labels.builder.POSE_WAIT_S`` of newer data without it
(the builder then counts it as missing its pose).
"""

from __future__ import annotations

import sqlite3
import threading
import time
from collections import deque

from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, PointCloud2

from selfsup_motion_ros.adapters.camera_info import camera_info_to_calibration
from selfsup_motion_ros.adapters.image import deferred_camera_frame
from selfsup_motion_ros.adapters.msg_types import stamp_to_ns
from selfsup_motion_ros.core.health import OK, WARN, Backoff, RateMeter
from selfsup_motion_ros.core.pose_buffer import PoseBuffer
from selfsup_motion_ros.core.types import CameraCalibration, CameraFrame, NS_PER_S
from selfsup_motion_ros.labels.builder import WindowBuilder
from selfsup_motion_ros.nodes.ros_types import sensor_qos, sweep_or_reject
from selfsup_motion_ros.nodes.settings import LabelerSettings
from selfsup_motion_ros.nodes.worker_node import WorkerNode
from selfsup_motion_ros.training.replay_buffer import ReplayBuffer

# Windows kept in memory while the replay buffer cannot be written (a full disk), retried with a back-off from 1 s
# doubling to 30 s; beyond this many the oldest are dropped and counted.
_MAX_UNSTORED = 32


class LabelerNode(WorkerNode):
    """Subscribes LiDAR, every configured camera's image and camera_info, /tf and /tf_static."""

    NAME = "labeler"
    SETTINGS = LabelerSettings

    def setup(self) -> None:
        s = self.settings
        topics = self.config.topics
        self.poses = PoseBuffer()
        self.builder = WindowBuilder(config=self.config.labels, grid=self.config.grid, poses=self.poses,
                                     cameras=tuple(c.name for c in topics.cameras), map_frame=topics.map_frame,
                                     base_frame=topics.base_frame)
        self.buffer = ReplayBuffer(s.buffer_path or self.config.replay.path, max_windows=self.config.replay.max_windows,
                                   max_bytes=self.config.replay.max_bytes)
        self._queue: deque = deque()
        self.gate = self.builder.pose_gate(self.poses)
        self._queue_lock = threading.Lock()
        self._calibrations: dict[str, CameraCalibration] = {}
        self.sweep_rate = RateMeter()
        self.image_rates = {c.name: RateMeter() for c in topics.cameras}
        self.counts = {"sweeps_received": 0, "windows_written": 0, "input_dropped_queue": 0, "storage_errors": 0,
                       "windows_dropped_unstorable": 0, "inputs_after_last_pass": 0}
        self._unstored: deque = deque()
        self._store_retry_at, self._storage_error = 0.0, ""
        self._store_lock = threading.Lock()
        self._store_backoff = Backoff(initial_s=1.0, max_s=30.0)

        inputs = MutuallyExclusiveCallbackGroup()
        sensor = sensor_qos(s.sensor_reliability)
        self._lidar = self.create_subscription(PointCloud2, topics.lidar, self._on_sweep, sensor,
                                               callback_group=inputs)
        for cam in topics.cameras:
            image_type = CompressedImage if cam.image_transport == "compressed" else Image
            self.create_subscription(image_type, cam.image_topic, lambda m, c=cam.name: self._on_image(m, c),
                                     sensor, callback_group=inputs)
            self.create_subscription(CameraInfo, cam.info_topic, lambda m, c=cam.name: self._on_info(m, c), 10,
                                     callback_group=inputs)
        # One callback group for every input: the worker sees sweeps, images and /tf in arrival order, which a time
        # jump (a looping bag) needs to be cut cleanly between the two passes.
        self.subscribe_tf(lambda transforms, static: self._enqueue("tf_static" if static else "tf", transforms, None),
                          callback_group=inputs)

    def ready_message(self) -> str:
        return f"labelling {self._lidar.topic_name} + {len(self.config.topics.cameras)} cameras into {self.buffer.path}"

    @property
    def queued_inputs(self) -> int:
        """Inputs received that the worker has not taken yet (its backlog)."""
        with self._queue_lock:
            return len(self._queue)

    # -- callbacks: convert, validate, queue -----------------------------------------------------------------
    def _passes_done(self) -> bool:
        """Whether a looping replay has been labelled ``label_passes`` times (its later passes are not)."""
        return 0 < self.settings.label_passes <= self.gate.time_jumps

    def _enqueue(self, kind: str, item, stamp_ns: int | None) -> None:
        if self._passes_done():
            self.counts["inputs_after_last_pass"] += 1
            return
        with self._queue_lock:
            self._queue.append((kind, item, stamp_ns))
            newest = stamp_ns
            while newest is not None and self._queue and self._queue[0][2] is not None and \
                    newest - self._queue[0][2] > self.settings.queue_seconds * NS_PER_S:
                self._queue.popleft()
                self.counts["input_dropped_queue"] += 1
        self.wake.set()

    def _on_sweep(self, msg: PointCloud2) -> None:
        sweep = sweep_or_reject(msg, self.rejects)
        if sweep is None:
            return
        self.sweep_rate.tick()
        self.counts["sweeps_received"] += 1
        self.worker.input_arrived()
        self._enqueue("sweep", sweep, sweep.stamp_ns)

    def _on_info(self, msg: CameraInfo, camera: str) -> None:
        try:
            calibration = camera_info_to_calibration(msg, camera=camera)
        except ValueError as err:
            self.rejects.reject("malformed_camera_info", f"{camera}: {err}")
            return
        if self._calibrations.get(camera) is None:
            self.get_logger().info(f"{camera}: camera info {calibration.width}x{calibration.height}")
        self._calibrations[camera] = calibration
        self._enqueue("calibration", calibration, None)

    def _on_image(self, msg, camera: str) -> None:
        if camera not in self._calibrations:
            self.rejects.reject("camera_info_missing", f"{camera}: image before any camera_info; dropped")
            return
        self.image_rates[camera].tick()
        # Even the header read is the worker's (pixels are decoded only for the frames a window pairs).
        self._enqueue("image", (msg, camera), stamp_to_ns(msg.header.stamp))

    def _frame(self, msg, camera: str) -> CameraFrame | None:
        """The image as a camera frame whose pixels are decoded when a window pairs it, or None after counting
        why it was dropped (no image header, a size other than its camera info's)."""
        try:
            return deferred_camera_frame(msg, camera=camera, calibration=self._calibrations[camera])
        except ValueError as err:
            self.rejects.reject("bad_image", f"{camera}: {err}")
            return None

    # -- worker: pose gate, builder, labelling, buffer ----------------------------------------------------------
    def work(self) -> None:
        while not self.stopping.is_set():
            self.wake.wait(timeout=0.2)
            self.wake.clear()
            with self._queue_lock:
                items, self._queue = list(self._queue), deque()
            for kind, item, stamp in items:
                if kind in ("tf", "tf_static"):
                    try:
                        self.gate.add_transforms(item, static=kind == "tf_static")
                    except ValueError as err:  # e.g. one message whose samples of an edge go back in time
                        self.rejects.reject("inconsistent_tf", str(err))
                    continue
                if kind == "image":
                    kind, item = "frame", self._frame(*item)
                    if item is None:
                        continue
                self.gate.add(kind, item, stamp, frame_id=item.frame_id if stamp is not None else None)
                if self._passes_done():  # this item began a pass not to label: the rest of it goes
                    with self._queue_lock:
                        self._queue.clear()
                    break
            if items:
                self.gate.release()
                self._store(self.builder.process())

    def _store(self, windows) -> None:
        """Write windows to the replay buffer. A storage error (a full disk, an I/O error) is counted, not fatal:
        the windows wait in memory (at most ``_MAX_UNSTORED``) and are retried after a back-off. Safe to call from
        another thread beside the worker's calls (one at a time)."""
        with self._store_lock:
            self._unstored.extend(windows)
            while len(self._unstored) > _MAX_UNSTORED:
                self._unstored.popleft()
                self.counts["windows_dropped_unstorable"] += 1
            if time.monotonic() < self._store_retry_at:
                return
            while self._unstored:
                window = self._unstored[0]
                try:
                    self.buffer.add(window.to_bytes(), stamp_ns=window.stamp_ns, scene=self.settings.scene,
                                    window_id=f"{self.settings.scene}-{window.stamp_ns}")
                except ValueError as err:  # e.g. a point beyond the format's +-327 m
                    self._unstored.popleft()
                    self.rejects.reject("unstorable_window", str(err))
                    continue
                except (sqlite3.Error, OSError) as err:
                    self.counts["storage_errors"] += 1
                    self._storage_error = f"{type(err).__name__}: {err}"
                    delay = self._store_backoff.failed()
                    self.get_logger().warning(f"replay buffer not writable ({self._storage_error}); "
                                              f"{len(self._unstored)} windows wait, retry in {delay:.0f} s")
                    self._store_retry_at = time.monotonic() + delay
                    return
                self._unstored.popleft()
                self._storage_error = ""
                self._store_backoff.reset()
                self.counts["windows_written"] += 1
                self.worker.produced()

    def health_values(self) -> dict[str, str]:
        stats, fill = self.builder.stats, self.buffer.stats()
        return {
            "sweep_rate_hz": f"{self.sweep_rate.rate_hz():.2f}",
            **{f"image_rate_hz.{c}": f"{m.rate_hz():.2f}" for c, m in self.image_rates.items()},
            "windows_labelled": str(stats.windows),
            "windows_skipped": str(stats.skipped()),
            "skipped_backlog": str(stats.skipped_backlog),
            "skipped_missing_sweep": str(stats.skipped_missing_sweep),
            "skipped_missing_pose": str(stats.skipped_missing_pose),
            "sweeps_out_of_order": str(stats.sweeps_out_of_order),
            "camera_missing_info": str(stats.camera_missing_info),
            "camera_missing_frames": str(stats.camera_missing_frames),
            "camera_missing_pose": str(stats.camera_missing_pose),
            "camera_bad_frame": str(stats.camera_bad_frame),
            "camera_future_stamp": str(stats.camera_future_stamp),
            "camera_duplicate_frame": str(stats.camera_duplicate_frame),
            "dropped_buffer_full": str(stats.dropped_buffer_full),
            "builder_time_jumps": str(stats.time_jumps),
            "buffer_windows": str(fill.count),
            "buffer_fill": f"{max(fill.fill_windows, fill.fill_bytes):.3f}",
            "queued_inputs": str(self.queued_inputs),
            "held_for_pose": str(len(self.gate)),
            "pose_wait_expired": str(self.gate.expired),
            "tf_time_jumps": str(self.gate.time_jumps),
            "windows_unstored": str(len(self._unstored)),
            **{k: str(v) for k, v in self.counts.items()},
        }

    def health_state(self) -> tuple[int, str | None]:
        if self._storage_error:
            return WARN, f"replay buffer not writable ({self._storage_error}), {len(self._unstored)} windows wait"
        return OK, self.builder.stats.last_problem or None

    def close(self) -> None:
        self.buffer.close()


def main(args: list[str] | None = None) -> None:
    LabelerNode.main(args)


if __name__ == "__main__":
    main()
