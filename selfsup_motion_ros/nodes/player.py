"""Bag player node: publishes a bag's raw CDR messages at their recorded timing, with /clock for use_sim_time."""

from __future__ import annotations

import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock

from selfsup_motion_ros.core.topics import root_topic
from selfsup_motion_ros.core.types import NS_PER_S
from selfsup_motion_ros.data.playback import (ClockTick, Pacer, bag_span, raw_messages, recorded_topics,
                                              with_clock)
from selfsup_motion_ros.nodes.params import declare_settings
from selfsup_motion_ros.nodes.ros_types import exit_on_help, message_class, qos_of
from selfsup_motion_ros.nodes.settings import PlayerSettings
from selfsup_motion_ros.ros_env import use_sensor_transport_profile


@dataclass
class PlaybackStats:
    """What one call to ``BagPlayer.play`` did."""

    messages: int = 0
    loops: int = 0
    max_lag_s: float = 0.0
    skipped: int = 0  # messages the bag's index lists that could not be read (damaged file), whole passes only
    error: str | None = None  # why playback stopped early (a damaged bag), else None


class BagPlayer(Node):
    """Publishes every topic of ``bag`` (or the selected ``topics``) with the QoS it was recorded with."""

    def __init__(self, bag: str | Path = "", *, context=None, **overrides) -> None:
        super().__init__("bag_player", context=context)
        # Keyword arguments are the defaults; --ros-args parameters (a params file, -p) override them.
        if bag:
            overrides["bag"] = str(bag)
        self.settings = declare_settings(self, PlayerSettings, **overrides)
        s = self.settings
        self._bag = Path(s.bag)
        self._span = bag_span(self._bag)
        if s.start_offset > 0 and s.start_offset >= self._span.duration_s:
            raise ValueError(f"bag player: start offset {s.start_offset} s is past the end of {self._bag} "
                             f"({self._span.duration_s:.1f} s long)")
        self._rate = s.rate
        self._start_offset_s = s.start_offset
        self._loop = s.loop
        self._passes = s.passes
        self._delay_s = s.delay_s
        self._duration_ns = int(s.duration * NS_PER_S)
        self._clock_period_ns = int(NS_PER_S / s.clock_hz) if s.clock_hz > 0 else 0
        topics = [root_topic(t) for t in s.topics if t] or None
        recorded = recorded_topics(self._bag)
        self._topics = list(recorded) if topics is None else topics
        unknown = sorted(set(self._topics) - set(recorded))
        if unknown:
            raise ValueError(f"topics not in bag {self._bag}: {unknown}; it has {sorted(recorded)}")
        # A bag names its topics as resolved in the root namespace; they are played relative to the player's own, so
        # that a namespaced system (-r __ns:=/car1) gets its bag on /car1/lidar_top, /car1/tf, ... and /car1/clock.
        self._topic_publishers = {
            name: self.create_publisher(message_class(recorded[name].msgtype), name.lstrip("/"), qos_of(recorded[name]))
            for name in self._topics
        }
        self._clock_publisher = self.create_publisher(Clock, "clock", 10) if self._clock_period_ns else None
        self.get_logger().info(f"playing {self._bag} ({len(self._topics)} topics) at {s.rate}x")

    def _wait_for_subscribers(self, stop: threading.Event) -> None:
        """Wait until every topic's publisher has matched a subscriber, at most ``delay_s``: a message published
        before its subscriber is matched on the publisher's side is lost to that subscriber."""
        deadline = time.monotonic() + self._delay_s
        while not stop.is_set() and time.monotonic() < deadline:
            if all(p.get_subscription_count() > 0 for p in self._topic_publishers.values()):
                return
            stop.wait(0.05)

    def play(self, stop: threading.Event | None = None) -> PlaybackStats:
        """Publish the bag (again and again with ``loop``, ``passes`` times if set) until it ends or ``stop`` is
        set."""
        stop = stop or threading.Event()
        stats = PlaybackStats()
        pacer = Pacer(rate=self._rate, sleep=lambda s: stop.wait(s))
        self._wait_for_subscribers(stop)
        while not stop.is_set():
            events = raw_messages(self._bag, topics=self._topics, start_offset_s=self._start_offset_s)
            if self._clock_publisher is not None:
                events = with_clock(events, clock_period_ns=self._clock_period_ns)
            pacer.restart()
            published, whole_pass = self._play_pass(events, pacer, stop, stats)
            stats.messages += published
            if stats.error is not None:
                break
            stats.loops += 1
            if whole_pass and not self._start_offset_s and not self._duration_ns:
                listed = sum(self._span.message_counts.get(t, 0) for t in self._topics)
                if published < listed:
                    stats.skipped += listed - published
                    self.get_logger().warning(f"{listed - published} of the {listed} messages that {self._bag}'s "
                                              f"index lists could not be read (a damaged file); skipped")
            if not self._loop or 0 < self._passes <= stats.loops:
                break
        stats.max_lag_s = pacer.max_lag_s
        return stats

    def _play_pass(self, events, pacer: Pacer, stop: threading.Event, stats: PlaybackStats) -> tuple[int, bool]:
        """Publish one pass of ``events``: (messages published, whether the pass reached the bag's end). A bag
        that breaks mid-file ends playback with ``stats.error`` set."""
        published, first_ns = 0, None
        try:
            for event in events:
                first_ns = event.stamp_ns if first_ns is None else first_ns
                if self._duration_ns and event.stamp_ns - first_ns > self._duration_ns:
                    return published, False
                pacer.wait_until(event.stamp_ns)
                if stop.is_set():
                    return published, False
                if isinstance(event, ClockTick):
                    clock = Clock()
                    clock.clock.sec, clock.clock.nanosec = divmod(event.stamp_ns, NS_PER_S)
                    self._clock_publisher.publish(clock)
                else:
                    self._topic_publishers[event.topic].publish(event.data)
                    published += 1
        except Exception as err:  # rosbags raises many types for a damaged chunk
            if stop.is_set():
                return published, False
            stats.error = f"{self._bag} is damaged after {stats.messages + published} messages: " \
                          f"{type(err).__name__}: {err}"
            self.get_logger().error(stats.error)
            return published, False
        return published, True


def main(args: list[str] | None = None) -> PlaybackStats:
    """Run the player until the bag ends or SIGINT / SIGTERM; parameters come from --ros-args.

    The signals only set a stop flag (rclpy's own handler would shut the context down under a publishing thread):
    playback stops between two messages and the node, executor and context are taken down in order."""
    args = sys.argv if args is None else args
    exit_on_help("bag_player", args)
    use_sensor_transport_profile()
    stop = threading.Event()
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    stats = PlaybackStats()
    player = executor = spinner = None
    try:
        player = BagPlayer()
        executor = SingleThreadedExecutor()
        executor.add_node(player)
        spinner = threading.Thread(target=executor.spin, daemon=True)
        spinner.start()
        stats = player.play(stop)
        player.get_logger().info(f"published {stats.messages} messages in {stats.loops} loop(s), "
                                 f"max lag {stats.max_lag_s * 1e3:.1f} ms"
                                 + (", stopped by a signal" if stop.is_set() else ""))
    finally:
        stop.set()
        if executor is not None:
            executor.shutdown()
        if spinner is not None:
            spinner.join(timeout=5.0)
        if player is not None:
            player.destroy_node()
        rclpy.try_shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return stats


def console_main() -> int:
    """``ros2 run selfsup_motion_ros bag_player --ros-args ...``: exit 1 when a damaged bag stopped playback."""
    return 0 if main().error is None else 1


if __name__ == "__main__":
    sys.exit(console_main())
