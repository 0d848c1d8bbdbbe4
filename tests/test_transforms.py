"""Transform / Pose / TFMessage / Odometry <-> SE3, and the stamp and message-building helpers they rely on."""

from __future__ import annotations

import math

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from selfsup_motion_ros.adapters.msg_types import (
    ns_to_stamp,
    rosbags_message_types,
    stamp_to_ns,
)
from selfsup_motion_ros.adapters.transforms import (
    odometry_to_transform,
    pose_to_se3,
    poses_to_se3,
    se3_to_transform_stamped,
    tf_message_to_transforms,
    transform_to_se3,
    transforms_to_tf_message,
)
from selfsup_motion_ros.core.geometry import se3, yaw_to_rotation
from selfsup_motion_ros.core.pose_buffer import StampedTransform

S = math.sqrt(0.5)


def _transform(types, translation, quat):
    return types.new(types.Transform, translation=types.new(types.Vector3, x=translation[0], y=translation[1],
                                                           z=translation[2]),
                     rotation=types.new(types.Quaternion, x=quat[0], y=quat[1], z=quat[2], w=quat[3]))


def test_transform_yaw_90_hand_computed(types):
    T = transform_to_se3(_transform(types, (1.0, 2.0, 3.0), (0.0, 0.0, S, S)))
    np.testing.assert_allclose(T, [[0, -1, 0, 1], [1, 0, 0, 2], [0, 0, 1, 3], [0, 0, 0, 1]], atol=1e-12)


def test_unnormalised_quaternion_is_normalised_and_zero_rejected(types):
    T = transform_to_se3(_transform(types, (0.0, 0.0, 0.0), (0.0, 0.0, 2.0, 2.0)))
    np.testing.assert_allclose(T[:3, :3], yaw_to_rotation(math.pi / 2), atol=1e-12)
    with pytest.raises(ValueError, match="Transform: quaternion of zero norm"):
        transform_to_se3(_transform(types, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0)))
    pose = types.new(types.Pose, position=types.new(types.Point, x=0.0, y=0.0, z=0.0),
                     orientation=types.new(types.Quaternion, x=0.0, y=0.0, z=0.0, w=0.0))
    with pytest.raises(ValueError, match="Pose: quaternion of zero norm"):
        pose_to_se3(pose)


def test_pose_to_se3(types):
    pose = types.new(types.Pose, position=types.new(types.Point, x=-1.0, y=0.5, z=0.0),
                     orientation=types.new(types.Quaternion, x=1.0, y=0.0, z=0.0, w=0.0))
    np.testing.assert_allclose(pose_to_se3(pose), se3(np.diag([1.0, -1.0, -1.0]), [-1.0, 0.5, 0.0]), atol=1e-12)


def _pose(types, position, quat):
    return types.new(types.Pose, position=types.new(types.Point, x=position[0], y=position[1], z=position[2]),
                     orientation=types.new(types.Quaternion, x=quat[0], y=quat[1], z=quat[2], w=quat[3]))


def test_poses_to_se3_is_pose_to_se3_of_each(types):
    poses = [_pose(types, (1.0, 2.0, 3.0), (0.0, 0.0, S, S)), _pose(types, (-1.0, 0.5, 0.0), (1.0, 0.0, 0.0, 0.0)),
             _pose(types, (0.0, 0.0, 0.0), (0.1, -0.2, 0.3, 2.0))]  # unnormalised
    stacked = poses_to_se3(poses)
    assert stacked.shape == (3, 4, 4)
    for T, pose in zip(stacked, poses):
        np.testing.assert_allclose(T, pose_to_se3(pose), atol=1e-12)
    assert poses_to_se3([]).shape == (0, 4, 4)
    with pytest.raises(ValueError, match="Pose: quaternion of zero norm"):
        poses_to_se3(poses + [_pose(types, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0))])


def test_tf_message_round_trip(types):
    T_map_base = se3(yaw_to_rotation(0.3), [10.0, -2.0, 0.1])
    T_base_cam = se3(yaw_to_rotation(-2.5), [1.5, 0.0, 1.6])
    tfs = [StampedTransform("map", "base_link", 1_500_000_000, T_map_base),
           StampedTransform("base_link", "cam_front", 1_500_000_007, T_base_cam)]
    out = tf_message_to_transforms(transforms_to_tf_message(tfs, types=types))
    assert [(t.parent_frame, t.child_frame, t.stamp_ns) for t in out] == [
        ("map", "base_link", 1_500_000_000), ("base_link", "cam_front", 1_500_000_007)]
    np.testing.assert_allclose(out[0].T_parent_child, T_map_base, atol=1e-12)
    np.testing.assert_allclose(out[1].T_parent_child, T_base_cam, atol=1e-12)


def test_transform_stamped_writes_unit_quaternion(types):
    msg = se3_to_transform_stamped(se3(yaw_to_rotation(math.pi / 2), [1, 2, 3]), parent_frame="map",
                                   child_frame="base_link", stamp_ns=3, types=types)
    q = msg.transform.rotation
    np.testing.assert_allclose([q.x, q.y, q.z, q.w], [0, 0, S, S], atol=1e-12)
    assert msg.header.frame_id == "map" and msg.child_frame_id == "base_link"
    with pytest.raises(ValueError, match=r"\(4, 4\)"):
        se3_to_transform_stamped(np.eye(3), parent_frame="a", child_frame="b", stamp_ns=0, types=types)


def test_odometry_from_deserialised_rosbags_message(jazzy_typestore):
    store = jazzy_typestore
    odom = store.types["nav_msgs/msg/Odometry"]
    types = rosbags_message_types(store)
    pwc = store.types["geometry_msgs/msg/PoseWithCovariance"]
    twc = store.types["geometry_msgs/msg/TwistWithCovariance"]
    twist = store.types["geometry_msgs/msg/Twist"]
    zero = types.new(types.Vector3, x=0.0, y=0.0, z=0.0)
    pose = types.new(types.Pose, position=types.new(types.Point, x=4.0, y=5.0, z=0.0),
                     orientation=types.new(types.Quaternion, x=0.0, y=0.0, z=S, w=S))
    msg = odom(header=types.header(stamp_ns=9_000_000_005, frame_id="odom"), child_frame_id="base_link",
               pose=pwc(pose=pose, covariance=np.zeros(36)),
               twist=twc(twist=twist(linear=zero, angular=zero), covariance=np.zeros(36)))
    msg = store.deserialize_cdr(store.serialize_cdr(msg, odom.__msgtype__), odom.__msgtype__)
    tf = odometry_to_transform(msg)
    assert (tf.parent_frame, tf.child_frame, tf.stamp_ns) == ("odom", "base_link", 9_000_000_005)
    np.testing.assert_allclose(tf.T_parent_child, se3(yaw_to_rotation(math.pi / 2), [4, 5, 0]), atol=1e-12)


def test_odometry_from_rclpy_message():
    nav_msgs = pytest.importorskip("nav_msgs.msg")
    msg = nav_msgs.Odometry()
    msg.header.frame_id, msg.child_frame_id = "map", "base_link"
    msg.header.stamp.sec, msg.header.stamp.nanosec = 3, 250
    msg.pose.pose.position.x = 2.0
    tf = odometry_to_transform(msg)
    assert (tf.parent_frame, tf.child_frame, tf.stamp_ns) == ("map", "base_link", 3_000_000_250)
    np.testing.assert_allclose(tf.T_parent_child, se3(None, [2, 0, 0]))


def test_stamps(types):
    stamp = ns_to_stamp(1_700_000_000_999_999_999, types)
    assert (stamp.sec, stamp.nanosec) == (1_700_000_000, 999_999_999)
    assert stamp_to_ns(stamp) == 1_700_000_000_999_999_999
    with pytest.raises(ValueError, match="-1 ns"):
        ns_to_stamp(-1, types)
    with pytest.raises(ValueError, match="outside"):
        ns_to_stamp(2**31 * 1_000_000_000, types)


def test_rosbags_new_names_missing_fields(jazzy_typestore):
    types = rosbags_message_types(jazzy_typestore)
    with pytest.raises(ValueError, match=r"geometry_msgs/msg/Vector3: missing fields \['z'\]"):
        types.new(types.Vector3, x=1.0, y=2.0)
    with pytest.raises(ValueError, match="lacks message types"):
        rosbags_message_types(get_typestore(Stores.EMPTY))
