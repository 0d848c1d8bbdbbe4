"""Shared pytest fixtures."""

from __future__ import annotations

import pytest
import rclpy
from rosbags.typesys import Stores, get_typestore

from selfsup_motion_ros.adapters.msg_types import rclpy_message_types, rosbags_message_types


@pytest.fixture(scope="session")
def jazzy_typestore():
    """rosbags' ROS 2 Jazzy typestore (the standard messages)."""
    return get_typestore(Stores.ROS2_JAZZY)


@pytest.fixture(params=["rclpy", "rosbags"])
def types(request, jazzy_typestore):
    """Message classes of each flavour: every adapter test runs on rclpy and on rosbags messages."""
    if request.param == "rclpy":
        return rclpy_message_types()
    return rosbags_message_types(jazzy_typestore)


@pytest.fixture(scope="session")
def ros_context():
    """An initialised rclpy context for tests that build a real ROS graph (DDS over loopback)."""
    from selfsup_motion_ros.ros_env import use_sensor_transport_profile

    use_sensor_transport_profile()  # as every node's main does: the graph's participants use the sensor transport
    context = rclpy.context.Context()
    rclpy.init(context=context)
    yield context
    rclpy.shutdown(context=context)


@pytest.fixture(scope="session")
def synthetic_bag(tmp_path_factory):
    """A 3 s synthetic scene (seed 7, six 320x180 cameras) written once per test session; about 10 s of CPU."""
    from selfsup_motion_ros.data.simulated import simulate_to_bag
    from selfsup_motion_ros.config import load_config

    out = tmp_path_factory.mktemp("synthetic") / "seed7-3s"
    simulate_to_bag(load_config(overrides={"sim": {"resolution": [320, 180]}}), seed=7, duration_s=3.0, out=out,
                    progress=False)
    return out
