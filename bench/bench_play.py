"""Bag playback at 1x over DDS: the raw-CDR player (``nodes.player.BagPlayer``) against a naive player measured in the
same run.

naive: deserialises every stored message into its rclpy object (``rclpy.serialization.deserialize_message``) and
       publishes the object, so rclpy serialises it again; same pacing (``data.playback.Pacer``) and /clock.
raw:   ``BagPlayer`` publishes the stored CDR bytes as they are.

A subscriber in another process (its own GIL) takes every topic of the bag raw (no deserialisation) with the recorded
QoS and notes when each message arrived. A message's lag is its arrival minus its due time (playback start + bag
offset / rate), transport included, with playback start = the first arrival (so opening the bag, which both players
do the same way, is reported apart as the start-up time); the k-th message of a topic is matched to the k-th one in
the bag. The real-time factor is the bag's duration over the wall time from the first arrival to the last.

    python bench/bench_play.py [BAG] [--duration 10] [--seed 11] [--rate 1.0] [--rounds 3]

Without BAG a synthetic scene of ``--duration`` seconds is simulated first (about 8 s of CPU per second at 800x450).
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock

from selfsup_motion_ros.core.types import NS_PER_S
from selfsup_motion_ros.data.playback import ClockTick, Pacer, raw_messages, recorded_topics, with_clock
from selfsup_motion_ros.nodes.player import BagPlayer
from selfsup_motion_ros.nodes.ros_types import message_class, qos_of


class NaivePlayer(Node):
    """The baseline: every message deserialised to its rclpy object, then published (serialised again)."""

    def __init__(self, bag: Path, *, rate: float, context) -> None:
        super().__init__("naive_bag_player", context=context)
        self._bag, self._rate = bag, rate
        recorded = recorded_topics(bag)
        self._classes = {name: message_class(t.msgtype) for name, t in recorded.items()}
        self._topic_publishers = {name: self.create_publisher(self._classes[name], name, qos_of(t))
                                  for name, t in recorded.items()}
        self._clock = self.create_publisher(Clock, "/clock", 10)

    def play(self) -> tuple[int, float]:
        """Publish the bag once; (messages published, the pacer's max lag [s])."""
        pacer, count = Pacer(rate=self._rate), 0
        for event in with_clock(raw_messages(self._bag), clock_period_ns=NS_PER_S // 100):
            pacer.wait_until(event.stamp_ns)
            if isinstance(event, ClockTick):
                clock = Clock()
                clock.clock.sec, clock.clock.nanosec = divmod(event.stamp_ns, NS_PER_S)
                self._clock.publish(clock)
                continue
            self._topic_publishers[event.topic].publish(deserialize_message(event.data, self._classes[event.topic]))
            count += 1
        return count, pacer.max_lag_s


def _count_messages(bag: str, matched, stop, results) -> None:
    """Subscriber process: arrival times (monotonic, system-wide on Linux) of every message of every bag topic;
    ``matched`` is set once every subscription has matched a publisher."""
    context = rclpy.context.Context()
    rclpy.init(context=context)
    node = Node("bench_play_counter", context=context)
    arrivals: dict[str, list[float]] = {}
    subscriptions = []
    for name, topic in recorded_topics(bag).items():
        arrivals[name] = []
        subscriptions.append(node.create_subscription(
            message_class(topic.msgtype), name, lambda _, times=arrivals[name]: times.append(time.monotonic()),
            qos_of(topic), raw=True))
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    while not stop.is_set():
        executor.spin_once(timeout_sec=0.02)
        if not matched.is_set() and all(s.get_publisher_count() > 0 for s in subscriptions):
            matched.set()
    results.put(arrivals)
    node.destroy_node()
    rclpy.shutdown(context=context)


@dataclass
class Run:
    """What one playback achieved."""

    name: str
    span_s: float
    startup_s: float
    wall_s: float
    sent: int
    received: int
    lags_s: np.ndarray
    pacer_max_lag_s: float
    per_topic: dict[str, tuple[int, int]]


def _play(name: str, bag: Path, *, rate: float, stamps: dict[str, list[int]], bag0: int) -> Run:
    """Play the bag once with player ``name`` to a subscriber process and measure the arrivals."""
    spawn = mp.get_context("spawn")
    matched, stop, results = spawn.Event(), spawn.Event(), spawn.Queue()
    counter = spawn.Process(target=_count_messages, args=(str(bag), matched, stop, results), daemon=True)
    counter.start()
    context = rclpy.context.Context()
    rclpy.init(context=context)
    player = (NaivePlayer(bag, rate=rate, context=context) if name == "naive"
              else BagPlayer(bag, rate=rate, delay_s=0.0, context=context))
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(player)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    try:
        # Matched from the subscriber's side; then a second for the writers' side, so no message is a late joiner's.
        if not matched.wait(60.0):
            raise RuntimeError("the subscriber process did not match the player's publishers within 60 s")
        time.sleep(1.0)
        start = time.monotonic()
        if name == "naive":
            sent, pacer_lag = player.play()
        else:
            stats = player.play()
            sent, pacer_lag = stats.messages, stats.max_lag_s
        wall = time.monotonic() - start
        time.sleep(1.0)  # let the last messages arrive
        stop.set()
        arrivals = results.get(timeout=30.0)
    finally:
        stop.set()
        counter.join(timeout=10.0)
        executor.shutdown()
        player.destroy_node()
        rclpy.shutdown(context=context)
    first = min(t[0] for t in arrivals.values() if t)
    last = max(t[-1] for t in arrivals.values() if t)
    lags, per_topic = [], {}
    for topic, times in arrivals.items():
        due = first + (np.asarray(stamps[topic][:len(times)], dtype=np.float64) - bag0) / NS_PER_S / rate
        lags.append(np.asarray(times) - due)
        per_topic[topic] = (len(stamps[topic]), len(times))
    return Run(name, last - first, first - start, wall, sent, sum(len(t) for t in arrivals.values()),
               np.concatenate(lags), pacer_lag, per_topic)


def _bag(args: argparse.Namespace, workdir: Path) -> Path:
    if args.bag:
        return Path(args.bag)
    from selfsup_motion_ros.data.simulated import simulate_to_bag
    from selfsup_motion_ros.config import load_config

    out = workdir / f"sim-seed{args.seed}-{args.duration:g}s"
    simulate_to_bag(load_config(), seed=args.seed, duration_s=args.duration, out=out)
    return out


def _report(run: Run, duration_s: float) -> dict[str, float]:
    row = {"rtf": duration_s / run.span_s, "p95_ms": float(np.percentile(run.lags_s, 95)) * 1e3,
           "max_ms": float(run.lags_s.max()) * 1e3, "player_max_ms": run.pacer_max_lag_s * 1e3, "sent": run.sent,
           "received": run.received}
    print(f"{run.name:>6}: real-time factor {row['rtf']:.3f} ({duration_s:.2f} s of bag arrived over "
          f"{run.span_s:.2f} s; start-up {run.startup_s * 1e3:.0f} ms, play() {run.wall_s:.2f} s), lag p95 "
          f"{row['p95_ms']:.1f} ms max {row['max_ms']:.1f} ms (player's own max {run.pacer_max_lag_s * 1e3:.1f} ms), "
          f"messages received/sent {run.received}/{run.sent}")
    short = {t: f"{got}/{n}" for t, (n, got) in run.per_topic.items() if got != n}
    if short:
        print(f"        topics short of messages (received/in bag): {short}")
    return row


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("bag", nargs="?", default="", help="bag to play (default: simulate one)")
    parser.add_argument("--duration", type=float, default=10.0, help="simulated scene length [s] without BAG")
    parser.add_argument("--seed", type=int, default=11, help="simulated scene seed without BAG")
    parser.add_argument("--rate", type=float, default=1.0, help="playback rate factor")
    parser.add_argument("--rounds", type=int, default=3, help="playbacks per player, alternating")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench_play_") as workdir:
        bag = _bag(args, Path(workdir))
        stamps: dict[str, list[int]] = {}
        for msg in raw_messages(bag):
            stamps.setdefault(msg.topic, []).append(msg.stamp_ns)
        bag0 = min(s[0] for s in stamps.values())
        duration_s = (max(s[-1] for s in stamps.values()) - bag0) / NS_PER_S / args.rate
        print(f"bag {bag}: {sum(map(len, stamps.values()))} messages on {len(stamps)} topics, "
              f"{duration_s * args.rate:.2f} s, played at {args.rate}x")
        rows: dict[str, list[dict[str, float]]] = {"naive": [], "raw": []}
        for _ in range(args.rounds):  # alternate, so that load from the machine's other users hits both alike
            for name in rows:
                rows[name].append(_report(_play(name, bag, rate=args.rate, stamps=stamps, bag0=bag0), duration_s))
    median = {name: {k: float(np.median([r[k] for r in runs])) for k in runs[0]} for name, runs in rows.items()}
    for name, m in median.items():
        print(f"median {name:>5}: real-time factor {m['rtf']:.3f}, lag p95 {m['p95_ms']:.1f} ms, max {m['max_ms']:.1f} "
              f"ms, player's own max {m['player_max_ms']:.1f} ms, received/sent {m['received']:.0f}/{m['sent']:.0f}")
    raw, naive = median["raw"], median["naive"]
    print(f"ratio raw / naive (medians of {args.rounds} rounds): real-time factor x{raw['rtf'] / naive['rtf']:.3f}, "
          f"lag p95 x{raw['p95_ms'] / max(naive['p95_ms'], 1e-3):.3f}, "
          f"max lag x{raw['max_ms'] / max(naive['max_ms'], 1e-3):.3f}, "
          f"player's own max lag x{raw['player_max_ms'] / max(naive['player_max_ms'], 1e-3):.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
