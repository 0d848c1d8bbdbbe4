"""The project's interface messages travel between two real rclpy nodes over DDS."""

from __future__ import annotations

import time

import numpy as np
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from selfsup_motion_msgs.msg import BevFlowGrid, TrackedObject, TrackedObjectArray
from tf2_msgs.msg import TFMessage


def _spin_until(executor, predicate, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)


def _roundtrip(ros_context, msg_type, message, topic: str, *, latched: bool = False):
    qos = QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)
    talker = Node("roundtrip_talker", context=ros_context)
    listener = Node("roundtrip_listener", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(talker)
    executor.add_node(listener)
    received = []
    try:
        publisher = talker.create_publisher(msg_type, topic, qos)
        listener.create_subscription(msg_type, topic, received.append, qos)
        _spin_until(executor, lambda: publisher.get_subscription_count() > 0)
        assert publisher.get_subscription_count() == 1, "listener never matched the talker"
        publisher.publish(message)
        _spin_until(executor, lambda: bool(received))
    finally:
        executor.shutdown()
        talker.destroy_node()
        listener.destroy_node()
    assert received, f"no {msg_type.__name__} arrived on {topic}"
    return received[0]


def test_bev_flow_grid_roundtrip_between_nodes(ros_context):
    height, width, horizons = 4, 6, [0.5, 1.0, -0.5]
    rng = np.random.default_rng(0)
    displacement = rng.normal(size=(len(horizons), height, width, 2)).astype(np.float32)
    valid = (rng.random((height, width)) > 0.5).astype(np.uint8)

    msg = BevFlowGrid()
    msg.header.frame_id = "base_link"
    msg.header.stamp.sec, msg.header.stamp.nanosec = 1_700_000_000, 250_000_000
    msg.info.resolution = 0.25
    msg.info.width, msg.info.height = width, height
    msg.info.origin.position.x, msg.info.origin.position.y = -0.75, -0.5
    msg.horizons = horizons
    msg.displacement = displacement.ravel().tolist()
    msg.valid = valid.ravel().tolist()
    msg.checkpoint_id = "motionnet-v000007"

    got = _roundtrip(ros_context, BevFlowGrid, msg, "/test/bev_flow")
    assert got.header.frame_id == "base_link"
    assert (got.header.stamp.sec, got.header.stamp.nanosec) == (1_700_000_000, 250_000_000)
    assert (got.info.width, got.info.height, got.info.resolution) == (width, height, 0.25)
    assert got.info.origin.position.x == -0.75
    np.testing.assert_allclose(np.asarray(got.horizons), horizons)
    np.testing.assert_array_equal(np.asarray(got.displacement, dtype=np.float32).reshape(displacement.shape),
                                  displacement)
    np.testing.assert_array_equal(np.frombuffer(bytes(got.valid), dtype=np.uint8).reshape(height, width), valid)
    assert got.checkpoint_id == "motionnet-v000007"


def test_tracked_objects_and_tf_roundtrip(ros_context):
    obj = TrackedObject(instance_id="inst-3", category="vehicle.car")
    obj.pose.position.x, obj.pose.orientation.w = 12.5, 1.0
    obj.size.x, obj.size.y, obj.size.z = 4.5, 1.9, 1.6
    obj.velocity.x = 8.0
    array = TrackedObjectArray(objects=[obj])
    array.header.frame_id = "map"
    got = _roundtrip(ros_context, TrackedObjectArray, array, "/test/objects")
    assert [o.instance_id for o in got.objects] == ["inst-3"]
    assert got.objects[0].category == "vehicle.car"
    assert (got.objects[0].size.x, got.objects[0].velocity.x, got.objects[0].pose.position.x) == (4.5, 8.0, 12.5)

    from geometry_msgs.msg import TransformStamped

    tf = TransformStamped()
    tf.header.frame_id, tf.child_frame_id = "base_link", "lidar_top"
    tf.transform.translation.z, tf.transform.rotation.w = 1.84, 1.0
    got_tf = _roundtrip(ros_context, TFMessage, TFMessage(transforms=[tf]), "/test/tf_static", latched=True)
    assert got_tf.transforms[0].child_frame_id == "lidar_top"
    assert got_tf.transforms[0].transform.translation.z == 1.84
