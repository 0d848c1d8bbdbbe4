"""The topic contract (design.md): the names of the sensor, TF and ground-truth topics and the frames they use."""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass, field

CAMERAS_NUSCENES = (
    "cam_front", "cam_front_left", "cam_front_right", "cam_back", "cam_back_left", "cam_back_right",
)


@dataclass(frozen=True)
class CameraTopics:
    """Topics of one camera; ``image_transport`` is ``compressed`` (sensor_msgs/CompressedImage) or ``raw``."""

    name: str
    image_topic: str
    info_topic: str
    image_transport: str = "compressed"

    def __post_init__(self) -> None:
        if self.image_transport not in ("compressed", "raw"):
            raise ValueError(f"camera {self.name}: image_transport must be 'compressed' or 'raw', "
                             f"got {self.image_transport!r}")


def _nuscenes_cameras() -> tuple[CameraTopics, ...]:
    return tuple(CameraTopics(name=c, image_topic=f"{c}/image_rect_compressed", info_topic=f"{c}/camera_info")
                 for c in CAMERAS_NUSCENES)


def root_topic(name: str) -> str:
    """``name`` resolved in the root namespace, as a bag records it: ``lidar_top`` -> ``/lidar_top``."""
    return name if name.startswith("/") else f"/{name}"


_TOPIC_NAME = re.compile(r"^/?[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*$")


@dataclass(frozen=True)
class TopicsConfig:
    """The topic contract (design.md); every name can be changed for another vehicle stack.

    Names are relative by default, so the nodes resolve them in their namespace (``-r __ns:=/car1`` moves the whole
    system to ``/car1/lidar_top``, ...); a name with a leading ``/`` stays absolute. Bags record names as resolved in
    the root namespace, and the offline tools read and write them so (``in_root``).
    """

    lidar: str = "lidar_top"
    cameras: tuple[CameraTopics, ...] = field(default_factory=_nuscenes_cameras)
    tf: str = "tf"
    tf_static: str = "tf_static"
    odom: str = "odom"
    clock: str = "clock"
    ground_truth: str = "ground_truth/objects"
    map_frame: str = "map"
    base_frame: str = "base_link"

    def __post_init__(self) -> None:
        names = {"lidar": self.lidar, "tf": self.tf, "tf_static": self.tf_static, "odom": self.odom,
                 "clock": self.clock, "ground_truth": self.ground_truth}
        names.update({f"cameras.{c.name}.{k}": getattr(c, k) for c in self.cameras for k in ("image_topic",
                                                                                               "info_topic")})
        bad = {k: v for k, v in names.items() if not _TOPIC_NAME.match(v)}
        if bad:
            raise ValueError(f"topics: not a ROS topic name (relative 'a/b' or absolute '/a/b'; no '~' in a name "
                             f"shared by the nodes): {bad}")

    def in_root(self) -> TopicsConfig:
        """The same contract with every topic resolved in the root namespace (how a bag names them)."""
        cameras = tuple(dataclasses.replace(c, image_topic=root_topic(c.image_topic),
                                            info_topic=root_topic(c.info_topic)) for c in self.cameras)
        return dataclasses.replace(self, lidar=root_topic(self.lidar), tf=root_topic(self.tf),
                                   tf_static=root_topic(self.tf_static), odom=root_topic(self.odom),
                                   clock=root_topic(self.clock), ground_truth=root_topic(self.ground_truth),
                                   cameras=cameras)
