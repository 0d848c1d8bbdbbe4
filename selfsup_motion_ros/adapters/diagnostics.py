"""Node health <-> diagnostic_msgs/DiagnosticArray (one DiagnosticStatus per node, values as KeyValue strings)."""

from __future__ import annotations

from typing import Any

from selfsup_motion_ros.adapters.msg_types import MessageTypes, stamp_to_ns
from selfsup_motion_ros.core.health import NodeHealth


def health_to_diagnostic_array(healths: list[NodeHealth], *, stamp_ns: int, types: MessageTypes) -> Any:
    """A DiagnosticArray holding one status per ``NodeHealth``."""
    statuses = [
        types.new(types.DiagnosticStatus, level=bytes([h.level]) if types.flavour == "rclpy" else h.level,
                  name=h.name, message=h.message, hardware_id=h.hardware_id,
                  values=[types.new(types.KeyValue, key=k, value=str(v)) for k, v in h.values.items()])
        for h in healths
    ]
    return types.new(types.DiagnosticArray, header=types.header(stamp_ns=stamp_ns, frame_id=""), status=statuses)


def diagnostic_array_to_health(msg: Any) -> tuple[int, list[NodeHealth]]:
    """(stamp_ns, healths) of a DiagnosticArray of either flavour."""
    healths = []
    for status in msg.status:
        level = status.level
        level = level[0] if isinstance(level, (bytes, bytearray)) else int(level)
        healths.append(NodeHealth(name=status.name, hardware_id=status.hardware_id, level=level,
                                  message=status.message, values={kv.key: kv.value for kv in status.values}))
    return stamp_to_ns(msg.header.stamp), healths
