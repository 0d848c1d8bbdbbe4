"""NodeHealth survives a DiagnosticArray round trip in both message flavours."""

from __future__ import annotations

import pytest
from rclpy.serialization import deserialize_message, serialize_message

from selfsup_motion_ros.adapters.diagnostics import diagnostic_array_to_health, health_to_diagnostic_array
from selfsup_motion_ros.adapters.msg_types import rclpy_message_types, rosbags_message_types
from selfsup_motion_ros.core.health import WARN, NodeHealth
from selfsup_motion_ros.data.bag import project_typestore


@pytest.mark.parametrize("flavour", ["rclpy", "rosbags"])
def test_health_round_trip(flavour):
    health = NodeHealth(name="predictor", hardware_id="cpu0", level=WARN, message="latency high",
                        values={"latency_p50_ms": "120.5", "sweeps_rejected.empty_sweep": "3"})
    if flavour == "rclpy":
        types = rclpy_message_types()
        msg = health_to_diagnostic_array([health], stamp_ns=7_000_000_123, types=types)
        msg = deserialize_message(serialize_message(msg), type(msg))
    else:
        store = project_typestore()
        types = rosbags_message_types(store)
        msg = health_to_diagnostic_array([health], stamp_ns=7_000_000_123, types=types)
        msg = store.deserialize_cdr(store.serialize_cdr(msg, msg.__msgtype__), msg.__msgtype__)
    stamp, healths = diagnostic_array_to_health(msg)
    assert stamp == 7_000_000_123
    assert healths == [health]
