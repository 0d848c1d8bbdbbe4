"""Bag player node: publishes a bag's raw CDR messages at their recorded timing, with /clock for use_sim_time."""

from __future__ import annotations

import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rosgraph_msgs.msg import Clock

from selfsup_motion_ros.data.playback import NS_PER_S, ClockTick, Pacer, raw_messages, recorded_topics, with_clock
from selfsup_motion_ros.nodes.ros_types import message_class, qos_of


@dataclass
class PlaybackStats:
    """What one call to ``BagPlayer.play`` did."""

    messages: int = 0
    loops: int = 0
    max_lag_s: float = 0.0


class BagPlayer(Node):
    """Publishes every topic of ``bag`` (or the selected ``topics``) with the QoS it was recorded with."""

    def __init__(self, bag: str | Path = "", *, rate: float = 1.0, start_offset_s: float = 0.0, loop: bool = False,
                 clock_hz: float = 100.0, topics: list[str] | None = None, delay_s: float = 1.0,
                 duration_s: float = 0.0, context=None) -> None:
        super().__init__("bag_player", context=context)
        # Keyword arguments are the defaults; --ros-args parameters (a params file, -p) override them.
        bag = self.declare_parameter("bag", str(bag)).value
        rate = self.declare_parameter("rate", float(rate)).value
        start_offset_s = self.declare_parameter("start_offset", float(start_offset_s)).value
        loop = self.declare_parameter("loop", bool(loop)).value
        # Like `ros2 bag play --playback-duration`: this much bag time from the start offset (0 = to the end).
        duration_s = self.declare_parameter("duration", float(duration_s)).value
        clock_hz = self.declare_parameter("clock_hz", float(clock_hz)).value
        topics = list(self.declare_parameter("topics", list(topics or [""])).value)
        # Like `ros2 bag play --delay`: up to this long for DDS discovery to match the subscribers (play starts as soon
        # as every topic has one).
        self._delay_s = self.declare_parameter("delay_s", float(delay_s)).value
        topics = [t for t in topics if t] or None
        if not bag:
            raise ValueError("bag player: parameter 'bag' (the bag directory) is required")
        if duration_s < 0:
            raise ValueError(f"bag player: duration must be >= 0 s (0 = to the end), got {duration_s}")
        if clock_hz < 0:
            raise ValueError(f"clock rate must be >= 0 Hz (0 = no /clock), got {clock_hz}")
        self._bag = Path(bag)
        if not self._bag.exists():
            raise ValueError(f"bag player: no bag at {self._bag}")
        self._rate = rate
        self._start_offset_s = start_offset_s
        self._loop = loop
        self._duration_ns = int(duration_s * NS_PER_S)
        self._clock_period_ns = int(NS_PER_S / clock_hz) if clock_hz > 0 else 0
        recorded = recorded_topics(self._bag)
        self._topics = list(recorded) if topics is None else topics
        unknown = sorted(set(self._topics) - set(recorded))
        if unknown:
            raise ValueError(f"topics not in bag {self._bag}: {unknown}; it has {sorted(recorded)}")
        self._topic_publishers = {
            name: self.create_publisher(message_class(recorded[name].msgtype), name, qos_of(recorded[name]))
            for name in self._topics
        }
        self._clock_publisher = self.create_publisher(Clock, "/clock", 10) if self._clock_period_ns else None
        self.get_logger().info(f"playing {self._bag} ({len(self._topics)} topics) at {rate}x")

    def _wait_for_subscribers(self, stop: threading.Event) -> None:
        """Wait until every topic's publisher has matched a subscriber, at most ``delay_s``: a message published
        before its subscriber is matched on the publisher's side is lost to that subscriber."""
        deadline = time.monotonic() + self._delay_s
        while not stop.is_set() and time.monotonic() < deadline:
            if all(p.get_subscription_count() > 0 for p in self._topic_publishers.values()):
                return
            stop.wait(0.05)

    def play(self, stop: threading.Event | None = None) -> PlaybackStats:
        """Publish the bag (again and again with ``loop``) until it ends or ``stop`` is set."""
        stop = stop or threading.Event()
        stats = PlaybackStats()
        pacer = Pacer(rate=self._rate, sleep=lambda s: stop.wait(s))
        self._wait_for_subscribers(stop)
        while not stop.is_set():
            events = raw_messages(self._bag, topics=self._topics, start_offset_s=self._start_offset_s)
            if self._clock_publisher is not None:
                events = with_clock(events, clock_period_ns=self._clock_period_ns)
            pacer.restart()
            first_ns = None
            for event in events:
                first_ns = event.stamp_ns if first_ns is None else first_ns
                if self._duration_ns and event.stamp_ns - first_ns > self._duration_ns:
                    break
                pacer.wait_until(event.stamp_ns)
                if stop.is_set():
                    break
                if isinstance(event, ClockTick):
                    clock = Clock()
                    clock.clock.sec, clock.clock.nanosec = divmod(event.stamp_ns, NS_PER_S)
                    self._clock_publisher.publish(clock)
                else:
                    self._topic_publishers[event.topic].publish(event.data)
                    stats.messages += 1
            stats.loops += 1
            if not self._loop:
                break
        stats.max_lag_s = pacer.max_lag_s
        return stats


def main(args: list[str] | None = None) -> PlaybackStats:
    """Run the player until the bag ends or SIGINT; parameters come from --ros-args."""
    rclpy.init(args=sys.argv if args is None else args)
    stop = threading.Event()
    rclpy.get_default_context().on_shutdown(stop.set)  # SIGINT shuts the context down: stop playing
    stats = PlaybackStats()
    player = None
    try:
        player = BagPlayer()
        executor = SingleThreadedExecutor()
        executor.add_node(player)
        spinner = threading.Thread(target=executor.spin, daemon=True)
        spinner.start()
        stats = player.play(stop)
        player.get_logger().info(f"published {stats.messages} messages in {stats.loops} loop(s), "
                                 f"max lag {stats.max_lag_s * 1e3:.1f} ms")
        executor.shutdown()
        spinner.join(timeout=5.0)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass  # SIGINT mid-bag is how a replay is cut short
    finally:
        stop.set()
        if player is not None:
            player.destroy_node()
        rclpy.try_shutdown()
    return stats


if __name__ == "__main__":
    main()
