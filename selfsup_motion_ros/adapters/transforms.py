"""geometry_msgs / tf2_msgs / nav_msgs poses <-> (4, 4) SE3 matrices and ``StampedTransform`` tuples."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from selfsup_motion_ros.adapters.msg_types import MessageTypes, stamp_to_ns
from selfsup_motion_ros.core.geometry import rotation_to_quat, se3_from_quat
from selfsup_motion_ros.core.pose_buffer import StampedTransform


def _quat(q: Any) -> np.ndarray:
    return np.array([q.x, q.y, q.z, q.w], dtype=np.float64)


def _se3(quat: np.ndarray, translation: np.ndarray, what: str) -> np.ndarray:
    try:
        return se3_from_quat(quat, translation)
    except ValueError as err:
        raise ValueError(f"{what}: {err}") from err


def transform_to_se3(transform: Any) -> np.ndarray:
    """(4, 4) matrix of a geometry_msgs/Transform (``translation`` [m], ``rotation`` quaternion, normalised here).

    Raises:
        ValueError: if the quaternion has zero norm.
    """
    t, q = transform.translation, transform.rotation
    return _se3(_quat(q), np.array([t.x, t.y, t.z]), "geometry_msgs/Transform")


def pose_to_se3(pose: Any) -> np.ndarray:
    """(4, 4) matrix of a geometry_msgs/Pose (``position`` [m], ``orientation`` quaternion, normalised here).

    Raises:
        ValueError: if the quaternion has zero norm.
    """
    p, q = pose.position, pose.orientation
    return _se3(_quat(q), np.array([p.x, p.y, p.z]), "geometry_msgs/Pose")


def poses_to_se3(poses: Sequence[Any]) -> np.ndarray:
    """(N, 4, 4) matrices of N geometry_msgs/Pose, as ``pose_to_se3`` each, in one quaternion conversion (a
    ground-truth message carries a pose per box; one by one they cost more than reading the bag).

    Raises:
        ValueError: if a quaternion has zero norm.
    """
    quats = np.array([_quat(p.orientation) for p in poses], dtype=np.float64).reshape(-1, 4)
    if not len(quats):
        return np.zeros((0, 4, 4))
    return _se3(quats, np.array([(p.position.x, p.position.y, p.position.z) for p in poses]), "geometry_msgs/Pose")


def transform_stamped_to_tuple(msg: Any) -> StampedTransform:
    """StampedTransform (header.frame_id, child_frame_id, stamp [ns], T_parent_child) of a TransformStamped."""
    return StampedTransform(parent_frame=msg.header.frame_id, child_frame=msg.child_frame_id,
                            stamp_ns=stamp_to_ns(msg.header.stamp), T_parent_child=transform_to_se3(msg.transform))


def tf_message_to_transforms(msg: Any) -> list[StampedTransform]:
    """Every transform of a tf2_msgs/TFMessage (from /tf or /tf_static), in message order."""
    return [transform_stamped_to_tuple(t) for t in msg.transforms]


def odometry_to_transform(msg: Any) -> StampedTransform:
    """nav_msgs/Odometry's pose as a StampedTransform (header.frame_id, e.g. ``odom`` or ``map``; child_frame_id,
    e.g. ``base_link``; stamp [ns]; T_parent_child). Twist and covariances are not used."""
    return StampedTransform(parent_frame=msg.header.frame_id, child_frame=msg.child_frame_id,
                            stamp_ns=stamp_to_ns(msg.header.stamp), T_parent_child=pose_to_se3(msg.pose.pose))


def _quat_and_translation(T: np.ndarray, what: str) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """((x, y, z, w) unit quaternion with w >= 0, (x, y, z) translation) of a (4, 4) rigid transform."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"{what} must be (4, 4), got shape {T.shape}")
    return tuple(float(v) for v in rotation_to_quat(T[:3, :3])), tuple(float(v) for v in T[:3, 3])


def se3_to_pose(T: np.ndarray, *, types: MessageTypes) -> Any:
    """geometry_msgs/Pose of a (4, 4) rigid transform (orientation as a unit quaternion with w >= 0)."""
    (x, y, z, w), (px, py, pz) = _quat_and_translation(T, "pose")
    return types.new(types.Pose, position=types.new(types.Point, x=px, y=py, z=pz),
                     orientation=types.new(types.Quaternion, x=x, y=y, z=z, w=w))


def se3_to_transform(T: np.ndarray, *, types: MessageTypes) -> Any:
    """geometry_msgs/Transform of a (4, 4) rigid transform (rotation written as a unit quaternion with w >= 0)."""
    (x, y, z, w), (tx, ty, tz) = _quat_and_translation(T, "transform")
    return types.new(types.Transform, translation=types.new(types.Vector3, x=tx, y=ty, z=tz),
                     rotation=types.new(types.Quaternion, x=x, y=y, z=z, w=w))


def se3_to_transform_stamped(T_parent_child: np.ndarray, *, parent_frame: str, child_frame: str, stamp_ns: int,
                             types: MessageTypes) -> Any:
    """geometry_msgs/TransformStamped of a (4, 4) ``T_parent_child`` at ``stamp_ns`` [ns]."""
    return types.new(types.TransformStamped, header=types.header(stamp_ns=stamp_ns, frame_id=parent_frame),
                     child_frame_id=child_frame, transform=se3_to_transform(T_parent_child, types=types))


def transforms_to_tf_message(transforms: Iterable[StampedTransform], *, types: MessageTypes) -> Any:
    """tf2_msgs/TFMessage of StampedTransforms (or any (parent, child, stamp_ns, T) tuples), in order."""
    return types.new(types.TFMessage, transforms=[
        se3_to_transform_stamped(T, parent_frame=parent, child_frame=child, stamp_ns=stamp, types=types)
        for parent, child, stamp, T in transforms])
