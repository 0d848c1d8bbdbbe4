"""selfsup_motion_msgs/TrackedObjectArray <-> core ``BoxSet`` (ground-truth boxes with persistent instance ids)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from selfsup_motion_ros.adapters.msg_types import MessageTypes, stamp_to_ns
from selfsup_motion_ros.adapters.transforms import poses_to_se3, se3_to_pose
from selfsup_motion_ros.core.types import BoxSet, TrackedBox

TRACKED_OBJECT = "selfsup_motion_msgs/msg/TrackedObject"
TRACKED_OBJECT_ARRAY = "selfsup_motion_msgs/msg/TrackedObjectArray"


@dataclass(frozen=True)
class GroundTruthTypes:
    """The project's ground-truth message classes of one flavour (``rclpy`` or ``rosbags``)."""

    TrackedObject: type
    TrackedObjectArray: type


def rclpy_ground_truth_types() -> GroundTruthTypes:
    """The rclpy classes from the colcon-built selfsup_motion_msgs (imported here so the module needs no ROS)."""
    from selfsup_motion_msgs.msg import TrackedObject, TrackedObjectArray

    return GroundTruthTypes(TrackedObject=TrackedObject, TrackedObjectArray=TrackedObjectArray)


def rosbags_ground_truth_types(typestore: Any) -> GroundTruthTypes:
    """The classes of a rosbags typestore that has the project's messages registered (``data.bag.project_typestore``).

    Raises:
        ValueError: if the typestore lacks them.
    """
    missing = [name for name in (TRACKED_OBJECT, TRACKED_OBJECT_ARRAY) if name not in typestore.types]
    if missing:
        raise ValueError(f"typestore lacks message types {missing}; register ros_ws/src/selfsup_motion_msgs/msg")
    return GroundTruthTypes(TrackedObject=typestore.types[TRACKED_OBJECT],
                            TrackedObjectArray=typestore.types[TRACKED_OBJECT_ARRAY])


def _vector3(values: np.ndarray, types: MessageTypes) -> Any:
    x, y, z = (float(v) for v in np.asarray(values, dtype=np.float64).reshape(3))
    return types.new(types.Vector3, x=x, y=y, z=z)


def box_set_to_message(box_set: BoxSet, *, types: MessageTypes, gt_types: GroundTruthTypes) -> Any:
    """TrackedObjectArray of a BoxSet: header (stamp, frame), one TrackedObject per box with pose, size
    (x = length, y = width, z = height [m]) and velocity [m/s]; NaN velocity (unknown) is kept as NaN.

    Raises:
        ValueError: if a box size is not three positive lengths.
    """
    objects = []
    for box in box_set.boxes:
        size = np.asarray(box.size, dtype=np.float64)
        if size.shape != (3,) or not np.all(size > 0):
            raise ValueError(f"box {box.instance_id!r}: size must be 3 positive lengths (l, w, h) m, got {size}")
        objects.append(types.new(gt_types.TrackedObject, instance_id=box.instance_id, category=box.category,
                                 pose=se3_to_pose(box.T_frame_box, types=types), size=_vector3(size, types),
                                 velocity=_vector3(box.velocity, types)))
    return types.new(gt_types.TrackedObjectArray,
                     header=types.header(stamp_ns=box_set.stamp_ns, frame_id=box_set.frame_id), objects=objects)


def message_to_box_set(msg: Any) -> BoxSet:
    """BoxSet of a TrackedObjectArray (rclpy or rosbags message): stamp [ns] and frame from the header."""
    objects = list(msg.objects)
    T_frame_boxes = poses_to_se3([o.pose for o in objects])
    boxes = [
        TrackedBox(instance_id=str(o.instance_id), category=str(o.category), T_frame_box=T,
                   size=np.array([o.size.x, o.size.y, o.size.z], dtype=np.float64),
                   velocity=np.array([o.velocity.x, o.velocity.y, o.velocity.z], dtype=np.float64))
        for o, T in zip(objects, T_frame_boxes)
    ]
    return BoxSet(stamp_ns=stamp_to_ns(msg.header.stamp), frame_id=msg.header.frame_id, boxes=boxes)
