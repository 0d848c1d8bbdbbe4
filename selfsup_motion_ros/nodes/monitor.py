"""Monitor node: prints the nodes' /diagnostics live, one block per node."""

from __future__ import annotations

import sys
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node

from selfsup_motion_ros.adapters.diagnostics import diagnostic_array_to_health
from selfsup_motion_ros.core.health import NodeHealth

_LEVELS = {0: "OK", 1: "WARN", 2: "ERROR", 3: "STALE"}


def format_health(healths: dict[str, NodeHealth]) -> str:
    """Text block per node: name, level, message, then its values two per line."""
    lines = []
    for name in sorted(healths):
        h = healths[name]
        lines.append(f"== {name} [{_LEVELS.get(h.level, h.level)}] {h.message}")
        items = [f"{k}={v}" for k, v in h.values.items()]
        for i in range(0, len(items), 3):
            lines.append("   " + "   ".join(f"{item:<38}" for item in items[i:i + 3]).rstrip())
    return "\n".join(lines)


class MonitorNode(Node):
    def __init__(self, *, context=None, period_s: float = 1.0, clear: bool = True) -> None:
        super().__init__("monitor", context=context)
        self.latest: dict[str, NodeHealth] = {}
        self._clear = clear
        self.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 20)
        self.create_timer(period_s, self._print)

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        _, healths = diagnostic_array_to_health(msg)
        for h in healths:
            self.latest[h.name] = h

    def _print(self) -> None:
        if self._clear:
            sys.stdout.write("\x1b[2J\x1b[H")
        stamp = time.strftime("%H:%M:%S")
        body = format_health(self.latest) if self.latest else "(no /diagnostics yet)"
        sys.stdout.write(f"selfsup-motion monitor  {stamp}\n{body}\n")
        sys.stdout.flush()


def main(*, period_s: float = 1.0, clear: bool = True, duration_s: float = 0.0) -> None:
    context = rclpy.context.Context()
    rclpy.init(args=sys.argv, context=context)
    node = MonitorNode(context=context, period_s=period_s, clear=clear)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    deadline = time.monotonic() + duration_s if duration_s > 0 else None
    try:
        while context.ok() and (deadline is None or time.monotonic() < deadline):
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass  # Ctrl-C / SIGINT is how the monitor stops
    finally:
        executor.shutdown()
        node.destroy_node()
        if context.ok():
            rclpy.shutdown(context=context)
