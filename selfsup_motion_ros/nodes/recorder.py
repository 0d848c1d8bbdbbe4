"""Recorder node: writes topics (raw CDR, as received) into an MCAP bag, viewable in Foxglove.

A topic given as ``name:type`` (e.g. ``/motion/bev_flow:selfsup_motion_msgs/msg/BevFlowGrid``) is subscribed at once;
a bare name is recorded once it appears on the graph, with the type the graph reports. The project's own types are
known to the bag's typestore, so their schemas go into the MCAP file.
"""

from __future__ import annotations

import threading
from pathlib import Path

from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosbags.rosbag2 import StoragePlugin, Writer

from selfsup_motion_ros.data.bag import project_typestore
from selfsup_motion_ros.nodes.params import declare_settings
from selfsup_motion_ros.nodes.ros_types import message_class, spin_node
from selfsup_motion_ros.nodes.settings import RecorderSettings


class RecorderNode(Node):
    """Records ``topics`` into the bag directory ``out`` (which must not exist yet)."""

    def __init__(self, *, context=None, **overrides) -> None:
        super().__init__("recorder", context=context)
        if isinstance(overrides.get("topics"), list):
            overrides["topics"] = tuple(overrides["topics"])
        self.settings = declare_settings(self, RecorderSettings, **overrides)
        out, entries = self.settings.out, self.settings.topics
        # Names as the graph resolves them (a relative name is in this node's namespace), which the bag keeps.
        typed = {self.resolve_topic_name(e.split(":", 1)[0]): e.split(":", 1)[1] for e in entries if ":" in e}
        self.wanted = [self.resolve_topic_name(e.split(":", 1)[0]) for e in entries]
        if Path(out).exists():
            raise ValueError(f"recorder: {out} exists already; choose a new directory")
        self._store = project_typestore()
        self._writer = Writer(Path(out), version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        self._lock = threading.Lock()
        self._connections = {}
        self.counts: dict[str, int] = {}
        for name, msgtype in typed.items():
            self._record(name, msgtype)
        self.create_timer(0.5, self._discover)
        self._discover()
        self.get_logger().info(f"ready: recording {self.wanted} to {out}")

    def _discover(self) -> None:
        for name, types in self.get_topic_names_and_types():
            if name in self.wanted and name not in self._connections and types:
                self._record(name, types[0])

    def _record(self, name: str, msgtype: str) -> None:
        with self._lock:
            self._connections[name] = self._writer.add_connection(name, msgtype, typestore=self._store)
        qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        self.create_subscription(message_class(msgtype), name, lambda data, t=name: self._write(t, data), qos,
                                 raw=True)
        self.get_logger().info(f"recording {name} ({msgtype})")

    def _write(self, topic: str, data: bytes) -> None:
        with self._lock:
            if self._writer is None:
                return
            self._writer.write(self._connections[topic], self.get_clock().now().nanoseconds, data)
            self.counts[topic] = self.counts.get(topic, 0) + 1

    def destroy_node(self) -> None:
        self.close()
        super().destroy_node()

    def close(self) -> None:
        with self._lock:
            if self._writer is not None:
                self._writer.close()
                self._writer = None
        self.get_logger().info(f"recorded {sum(self.counts.values())} messages: {self.counts}")


def main(args: list[str] | None = None) -> None:
    spin_node(RecorderNode, args, name="recorder")


if __name__ == "__main__":
    main()
