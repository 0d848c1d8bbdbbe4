"""ROS 2 bags (rosbag2 version 9, MCAP or sqlite3) of core types, written and read with rosbags — no ROS needed.

Writing follows the topic contract (design.md; names from ``TopicsConfig``):

| topic | type | content |
| --- | --- | --- |
| ``/lidar_top`` | sensor_msgs/PointCloud2 | x y z intensity float32 (+ ring uint16), frame ``lidar_top`` |
| ``/<cam>/image_rect_compressed`` | sensor_msgs/CompressedImage | jpeg (``image_transport: compressed``) |
| ``/<cam>/image_raw`` | sensor_msgs/Image | rgb8 (``image_transport: raw``) |
| ``/<cam>/camera_info`` | sensor_msgs/CameraInfo | intrinsics, frame ``<cam>`` |
| ``/tf`` | tf2_msgs/TFMessage | map -> base_link (ego pose) at every sensor stamp |
| ``/tf_static`` | tf2_msgs/TFMessage | base_link -> sensor frames, recorded with QoS transient local (latched) |
| ``/ground_truth/objects`` | selfsup_motion_msgs/TrackedObjectArray | boxes in frame map |

Each message's bag (log) time is its header stamp, so players replay sensor data at acquisition time.

Reading (``BagReader`` / ``read_bag``) dispatches on the message type, not the topic name, so bags of other tools work
too; it yields ``BagMessage(topic, stamp_ns, data)`` where ``stamp_ns`` is the bag's log time and ``data`` is:

| type | data |
| --- | --- |
| PointCloud2 | ``Sweep`` (header stamp and frame) |
| CompressedImage, Image | ``CameraFrame`` (RGB, decoded on first use); camera name from ``TopicsConfig`` or else the frame_id |
| CameraInfo | ``CameraCalibration`` |
| TFMessage (``/tf``, ``/tf_static``) | ``list[StampedTransform]`` |
| nav_msgs/Odometry (``/odom``) | ``list[StampedTransform]`` with the one pose header.frame_id -> child_frame_id |
| TrackedObjectArray | ``BoxSet`` |

Both transform kinds feed a ``PoseBuffer`` the same way (``add_transforms(data, static=topic == tf_static)``). A bag
with ``/odom`` and no ``/tf_static`` carries no extrinsics: the reader yields only the odometry poses, and the sensor
extrinsics must come from the configuration. Messages of other types are not yielded (``raw_messages`` gives them).
"""

from __future__ import annotations

import functools
import shutil
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import yaml
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from selfsup_motion_ros.adapters.camera_info import calibration_to_camera_info, camera_info_to_calibration
from selfsup_motion_ros.adapters.ground_truth import (
    TRACKED_OBJECT_ARRAY, box_set_to_message, message_to_box_set, rosbags_ground_truth_types,
)
from selfsup_motion_ros.adapters.image import (
    array_to_compressed_image, array_to_image, deferred_camera_frame, wrap_compressed_image,
)
from selfsup_motion_ros.adapters.msg_types import rosbags_message_types
from selfsup_motion_ros.adapters.pointcloud2 import array_to_pointcloud2, pointcloud2_to_sweep
from selfsup_motion_ros.adapters.transforms import (
    odometry_to_transform, tf_message_to_transforms, transforms_to_tf_message,
)
from selfsup_motion_ros.core.pose_buffer import StampedTransform
from selfsup_motion_ros.core.topics import CameraTopics, TopicsConfig
from selfsup_motion_ros.core.types import BoxSet, CameraCalibration, CameraFrame, NS_PER_S, Sweep

MSG_DIR = Path(__file__).resolve().parents[2] / "ros_ws" / "src" / "selfsup_motion_msgs" / "msg"
STORAGES = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}

POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
IMAGE = "sensor_msgs/msg/Image"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
ODOMETRY = "nav_msgs/msg/Odometry"

# rmw's "infinite" duration, as rosbag2 (Jazzy) records it for deadline, lifespan and lease duration.
_INFINITE = QosTime(9223372036, 854775807)


def _qos(durability: QosDurability, depth: int) -> Qos:
    return Qos(QosHistory.KEEP_LAST, depth, QosReliability.RELIABLE, durability, _INFINITE, _INFINITE,
               QosLiveliness.AUTOMATIC, _INFINITE, False)


LATCHED_QOS = _qos(QosDurability.TRANSIENT_LOCAL, 1)
DEFAULT_QOS = _qos(QosDurability.VOLATILE, 10)


@functools.cache
def project_typestore() -> Any:
    """rosbags typestore: ROS 2 Jazzy's types plus the project's messages (ros_ws/src/selfsup_motion_msgs/msg)."""
    store = get_typestore(Stores.ROS2_JAZZY)
    msg_files = sorted(MSG_DIR.glob("*.msg"))
    if not msg_files:
        raise ValueError(f"no .msg files in {MSG_DIR}; the project's interface package is missing")
    types: dict = {}
    for path in msg_files:
        types.update(get_types_from_msg(path.read_text(), f"selfsup_motion_msgs/msg/{path.stem}"))
    store.register(types)
    return store


class BagWriter:
    """Writes core objects to a new ROS 2 bag (a directory with metadata.yaml), as a context manager.

    Args:
        path: bag directory to create; it must not exist.
        topics: topic names and camera image transports.
        storage: ``mcap`` (default) or ``sqlite3``.
        jpeg_quality: JPEG quality of ``write_camera_frame`` on compressed topics, in [1, 100].

    A bag whose ``with`` block raises is aborted and its directory removed, so no half-written bag is left behind.
    ``set_custom_data`` entries are written to metadata.yaml's ``custom_data``.
    """

    def __init__(self, path: str | Path, *, topics: TopicsConfig | None = None, storage: str = "mcap",
                 jpeg_quality: int = 90) -> None:
        if storage not in STORAGES:
            raise ValueError(f"bag storage must be one of {sorted(STORAGES)}, got {storage!r}")
        self.path = Path(path)
        if self.path.exists():
            raise ValueError(f"bag path {self.path} already exists; choose a new path or remove it")
        self.topics = (topics or TopicsConfig()).in_root()  # a bag names topics as resolved in the root
        self.storage = storage
        self.jpeg_quality = jpeg_quality
        self._store = project_typestore()
        self._types = rosbags_message_types(self._store)
        self._gt_types = rosbags_ground_truth_types(self._store)
        self._cameras = {c.name: c for c in self.topics.cameras}
        self._writer: Writer | None = None
        self._connections: dict[str, Any] = {}
        self.counts: dict[str, int] = {}

    def __enter__(self) -> BagWriter:
        self._writer = Writer(self.path, version=9, storage_plugin=STORAGES[self.storage])
        self._writer.open()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        writer, self._writer = self._writer, None
        if writer is None:
            return
        if exc_type is None:
            writer.close()
            return
        writer.abort()
        shutil.rmtree(self.path, ignore_errors=True)

    def set_custom_data(self, key: str, value: str) -> None:
        """Store a string in metadata.yaml's ``custom_data`` (e.g. a conversion report as JSON)."""
        self._open_writer().set_custom_data(key, value)

    def _open_writer(self) -> Writer:
        if self._writer is None:
            raise ValueError(f"bag {self.path} is not open; use BagWriter in a with block")
        return self._writer

    def _write(self, topic: str, msgtype: str, msg: Any, stamp_ns: int, *, latched: bool = False) -> None:
        writer = self._open_writer()
        if topic not in self._connections:
            self._connections[topic] = writer.add_connection(
                topic, msgtype, typestore=self._store, offered_qos_profiles=[LATCHED_QOS if latched else DEFAULT_QOS])
            self.counts[topic] = 0
        conn = self._connections[topic]
        if conn.msgtype != msgtype:
            raise ValueError(f"topic {topic} already carries {conn.msgtype}, cannot also write {msgtype}")
        writer.write(conn, int(stamp_ns), self._store.serialize_cdr(msg, msgtype))
        self.counts[topic] += 1

    def _camera(self, camera: str) -> CameraTopics:
        if camera not in self._cameras:
            raise ValueError(f"camera {camera!r} is not in the topic config; known cameras: {sorted(self._cameras)}")
        return self._cameras[camera]

    def write_sweep(self, sweep: Sweep) -> None:
        """A LiDAR sweep as PointCloud2 on the lidar topic; points (N, 4) float32 x, y, z [m], intensity."""
        msg = array_to_pointcloud2(sweep.points, stamp_ns=sweep.stamp_ns, frame_id=sweep.frame_id, types=self._types,
                                   ring=sweep.ring)
        self._write(self.topics.lidar, POINTCLOUD2, msg, sweep.stamp_ns)

    def write_camera_frame(self, frame: CameraFrame) -> None:
        """A camera image, JPEG-encoded on a compressed topic or rgb8 on a raw one (per the camera's config)."""
        cam = self._camera(frame.camera)
        if cam.image_transport == "compressed":
            msg = array_to_compressed_image(frame.image, stamp_ns=frame.stamp_ns, frame_id=frame.frame_id,
                                            types=self._types, quality=self.jpeg_quality)
            self._write(cam.image_topic, COMPRESSED_IMAGE, msg, frame.stamp_ns)
        else:
            msg = array_to_image(frame.image, stamp_ns=frame.stamp_ns, frame_id=frame.frame_id, types=self._types)
            self._write(cam.image_topic, IMAGE, msg, frame.stamp_ns)

    def write_jpeg(self, *, stamp_ns: int, camera: str, frame_id: str, data: bytes) -> None:
        """Already-encoded JPEG bytes as a CompressedImage, unchanged (e.g. a nuScenes image file)."""
        cam = self._camera(camera)
        if cam.image_transport != "compressed":
            raise ValueError(f"camera {camera!r} has image_transport {cam.image_transport!r}; JPEG bytes need "
                             f"'compressed'")
        msg = wrap_compressed_image(data, stamp_ns=stamp_ns, frame_id=frame_id, types=self._types)
        self._write(cam.image_topic, COMPRESSED_IMAGE, msg, stamp_ns)

    def write_camera_info(self, *, stamp_ns: int, calibration: CameraCalibration) -> None:
        """The camera's CameraInfo at ``stamp_ns`` on its info topic."""
        cam = self._camera(calibration.camera)
        msg = calibration_to_camera_info(calibration, stamp_ns=stamp_ns, types=self._types)
        self._write(cam.info_topic, CAMERA_INFO, msg, stamp_ns)

    def write_ego_pose(self, *, stamp_ns: int, T_map_base: np.ndarray) -> None:
        """The ego pose, (4, 4) map -> base_link, on /tf at ``stamp_ns``."""
        self.write_transforms([StampedTransform(self.topics.map_frame, self.topics.base_frame, int(stamp_ns),
                                                T_map_base)])

    def write_transforms(self, transforms: Sequence[StampedTransform]) -> None:
        """One TFMessage on /tf, logged at the first transform's stamp."""
        if not transforms:
            raise ValueError("write_transforms needs at least one transform, got none")
        msg = transforms_to_tf_message(transforms, types=self._types)
        self._write(self.topics.tf, TF_MESSAGE, msg, transforms[0].stamp_ns)

    def write_static_transforms(self, extrinsics: Mapping[str, np.ndarray], *, stamp_ns: int,
                                parent_frame: str | None = None) -> None:
        """Sensor extrinsics, child frame -> (4, 4) ``T_parent_child`` (parent default base_link), as one latched
        TFMessage on /tf_static at ``stamp_ns`` (write it before the first sensor message)."""
        if not extrinsics:
            raise ValueError("write_static_transforms needs at least one extrinsic, got none")
        parent = parent_frame or self.topics.base_frame
        transforms = [StampedTransform(parent, child, int(stamp_ns), T) for child, T in extrinsics.items()]
        msg = transforms_to_tf_message(transforms, types=self._types)
        self._write(self.topics.tf_static, TF_MESSAGE, msg, stamp_ns, latched=True)

    def write_boxes(self, box_set: BoxSet) -> None:
        """Ground-truth boxes as a TrackedObjectArray on the ground-truth topic."""
        msg = box_set_to_message(box_set, types=self._types, gt_types=self._gt_types)
        self._write(self.topics.ground_truth, TRACKED_OBJECT_ARRAY, msg, box_set.stamp_ns)


class BagMessage(NamedTuple):
    """One message read back: its topic, bag log time [ns] and core object (see the module docstring)."""

    topic: str
    stamp_ns: int
    data: Any


@dataclass(frozen=True)
class TopicSummary:
    """One topic of a bag: type, message count, log-time span [ns] and mean rate [Hz] (0 for < 2 messages)."""

    topic: str
    msgtype: str
    count: int
    first_ns: int
    last_ns: int

    @property
    def rate_hz(self) -> float:
        span = self.last_ns - self.first_ns
        return (self.count - 1) * NS_PER_S / span if self.count > 1 and span > 0 else 0.0


CONVERTED_TYPES = (POINTCLOUD2, COMPRESSED_IMAGE, IMAGE, CAMERA_INFO, TF_MESSAGE, ODOMETRY, TRACKED_OBJECT_ARRAY)


class BagReader:
    """Reads a ROS 2 bag (directory, or a single .mcap / .db3 file) of any tool into core objects.

    Args:
        path: the bag.
        topics: topic names, used to name cameras by topic (other topics are read by type alone).

    Use as a context manager; ``messages`` iterates in log-time order.

    Raises:
        FileNotFoundError: if the path (or a directory's metadata.yaml) does not exist.
        ValueError: if the bag cannot be read (unknown storage, corrupt metadata, ...).
    """

    def __init__(self, path: str | Path, *, topics: TopicsConfig | None = None) -> None:
        self.path = Path(path)
        if not self.path.exists():
            raise FileNotFoundError(f"bag not found: {self.path}")
        self.topics_config = (topics or TopicsConfig()).in_root()
        self._camera_of_topic = {t: c.name for c in self.topics_config.cameras for t in (c.image_topic, c.info_topic)}
        self._store = project_typestore()
        try:
            self._reader = AnyReader([self.path], default_typestore=self._store)
        except AnyReaderError as err:
            raise ValueError(f"cannot read bag {self.path}: {err}") from err

    def __enter__(self) -> BagReader:
        try:
            self._reader.open()
        except AnyReaderError as err:
            raise ValueError(f"cannot open bag {self.path}: {err}") from err
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self._reader.close()

    @property
    def start_ns(self) -> int:
        """Log time of the first message [ns]."""
        return self._reader.start_time

    @property
    def end_ns(self) -> int:
        """Log time just past the last message [ns] (rosbags' convention: last + 1)."""
        return self._reader.end_time

    @property
    def message_count(self) -> int:
        """Number of messages in the bag."""
        return self._reader.message_count

    @property
    def custom_data(self) -> dict[str, str]:
        """metadata.yaml's ``custom_data`` (empty for a bag file without a metadata.yaml)."""
        meta = self.path / "metadata.yaml"
        if not meta.is_file():
            return {}
        info = yaml.safe_load(meta.read_text()).get("rosbag2_bagfile_information", {})
        return dict(info.get("custom_data") or {})

    @property
    def topic_types(self) -> dict[str, str]:
        """Topic -> message type of every connection (from the bag's index; nothing is read)."""
        return {c.topic: c.msgtype for c in self._reader.connections}

    @property
    def topic_counts(self) -> dict[str, int]:
        """Topic -> number of messages (from the bag's index; nothing is read)."""
        return {topic: int(info.msgcount) for topic, info in self._reader.topics.items()}

    def summary(self) -> dict[str, TopicSummary]:
        """Topic -> TopicSummary, in topic order. Reads through the whole bag (payloads are not deserialised)."""
        first: dict[str, int] = {}
        last: dict[str, int] = {}
        for conn, stamp, _ in self._reader.messages():
            first.setdefault(conn.topic, stamp)
            last[conn.topic] = stamp
        out = {}
        for topic, info in sorted(self._reader.topics.items()):
            msgtype = info.msgtype or "/".join(sorted({c.msgtype for c in info.connections}))
            out[topic] = TopicSummary(topic, msgtype, info.msgcount, first.get(topic, 0), last.get(topic, 0))
        return out

    def _connections(self, topics: Iterable[str] | None) -> list[Any]:
        conns = self._reader.connections
        if topics is None:
            return [c for c in conns if c.msgtype in CONVERTED_TYPES]
        wanted = set(topics)
        present = {c.topic for c in conns}
        if missing := sorted(wanted - present):
            raise ValueError(f"topics not in bag {self.path}: {missing}; it has {sorted(present)}")
        chosen = [c for c in conns if c.topic in wanted]
        if unsupported := sorted({f"{c.topic} ({c.msgtype})" for c in chosen if c.msgtype not in CONVERTED_TYPES}):
            raise ValueError(f"no conversion to core types for {unsupported}; use raw_messages for these")
        return chosen

    def _deserialize(self, data: bytes, msgtype: str) -> Any:
        # Bags that embed some types' definitions but not others: fall back to the project's typestore.
        store = self._reader.typestore if msgtype in self._reader.typestore.types else self._store
        return store.deserialize_cdr(data, msgtype)

    def raw_messages(self, topics: Iterable[str] | None = None) -> Iterator[tuple[str, int, Any]]:
        """(topic, log time [ns], deserialised rosbags message) of every message of ``topics`` (default all)."""
        wanted = None if topics is None else set(topics)
        conns = [c for c in self._reader.connections if wanted is None or c.topic in wanted]
        for conn, stamp, data in self._reader.messages(connections=conns):
            yield conn.topic, stamp, self._deserialize(data, conn.msgtype)

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
        """BagMessages of ``topics`` (default: every topic of a convertible type), in log-time order.

        Raises:
            ValueError: if a requested topic is not in the bag or has a type without a core conversion.
        """
        conns = self._connections(topics)
        if not conns:
            return
        for conn, stamp, data in self._reader.messages(connections=conns):
            msg = self._deserialize(data, conn.msgtype)
            yield BagMessage(conn.topic, stamp, self._convert(conn.topic, conn.msgtype, msg))

    def _convert(self, topic: str, msgtype: str, msg: Any) -> Any:
        if msgtype == POINTCLOUD2:
            return pointcloud2_to_sweep(msg)
        if msgtype in (COMPRESSED_IMAGE, IMAGE):
            camera = self._camera_of_topic.get(topic, msg.header.frame_id)
            return deferred_camera_frame(msg, camera=camera)
        if msgtype == CAMERA_INFO:
            return camera_info_to_calibration(msg, camera=self._camera_of_topic.get(topic))
        if msgtype == TF_MESSAGE:
            return tf_message_to_transforms(msg)
        if msgtype == ODOMETRY:
            return [odometry_to_transform(msg)]
        return message_to_box_set(msg)


def read_bag(path: str | Path, topics: Iterable[str] | None = None, *,
             topics_config: TopicsConfig | None = None) -> Iterator[BagMessage]:
    """Iterate the BagMessages of a bag (see ``BagReader.messages``); the bag stays open while iterating."""
    with BagReader(path, topics=topics_config) as reader:
        yield from reader.messages(topics)
