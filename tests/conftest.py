"""Shared pytest fixtures."""

from __future__ import annotations

import pytest
import rclpy


@pytest.fixture(scope="session")
def ros_context():
    """An initialised rclpy context for tests that build a real ROS graph (DDS over loopback)."""
    context = rclpy.context.Context()
    rclpy.init(context=context)
    yield context
    rclpy.shutdown(context=context)
