"""Bag playback without ROS: raw CDR messages in recording order, paced to wall time, with /clock ticks between them.

The player node only publishes what this yields, so pacing, offsets, looping and clock interleaving are tested here
without a ROS graph.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Iterator

from rosbags.interfaces import QosDurability, QosReliability
from rosbags.rosbag2 import Reader

from selfsup_motion_ros.core.types import NS_PER_S


@dataclass(frozen=True)
class RecordedTopic:
    """A topic as recorded: its name, ROS type (``pkg/msg/Name``) and the QoS the recorder was offered."""

    name: str
    msgtype: str
    depth: int = 10
    reliable: bool = True
    transient_local: bool = False


@dataclass(frozen=True)
class ClockTick:
    """Publish /clock at this bag time."""

    stamp_ns: int


@dataclass(frozen=True)
class RawMessage:
    """Publish ``data`` (CDR with its encapsulation header, as stored) on ``topic``, recorded at ``stamp_ns``."""

    topic: str
    stamp_ns: int
    data: bytes


@dataclass(frozen=True)
class BagSpan:
    """What a bag's index says: first and last stamp [ns] and the message count of each topic."""

    start_ns: int
    end_ns: int
    message_counts: dict[str, int]

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) / NS_PER_S


def bag_span(path: str | Path) -> BagSpan:
    """The index of the bag at ``path``; ValueError in one line when it is missing, not a bag or unreadable."""
    path = Path(path)
    if not path.exists():
        raise ValueError(f"no bag at {path}")
    try:
        with Reader(path) as reader:
            counts: dict[str, int] = {}
            for conn in reader.connections:
                counts[conn.topic] = counts.get(conn.topic, 0) + conn.msgcount
            return BagSpan(reader.start_time, reader.end_time, counts)
    except Exception as err:  # rosbags and its storage plugins raise many types for damaged files
        raise ValueError(f"cannot read bag {path}: {type(err).__name__}: {err}") from None


def recorded_topics(path: str | Path) -> dict[str, RecordedTopic]:
    """Topics of the bag at ``path`` with the QoS they were recorded with.

    A topic recorded with transient-local durability by any publisher is replayed transient local (``/tf_static`` and
    other latched topics); bags without QoS metadata get transient local for ``/tf_static`` only, as every TF
    listener expects.
    """
    with Reader(Path(path)) as reader:
        topics: dict[str, RecordedTopic] = {}
        for conn in reader.connections:
            profiles = list(getattr(conn.ext, "offered_qos_profiles", None) or [])
            latched = any(p.durability == QosDurability.TRANSIENT_LOCAL for p in profiles)
            if not profiles and conn.topic.endswith("tf_static"):
                latched = True
            reliable = not profiles or any(p.reliability != QosReliability.BEST_EFFORT for p in profiles)
            depth = max([p.depth for p in profiles if p.depth > 0] or [10])
            topics[conn.topic] = RecordedTopic(conn.topic, conn.msgtype, depth=depth, reliable=reliable,
                                               transient_local=latched)
        return topics


def raw_messages(path: str | Path, *, topics: Iterable[str] | None = None,
                 start_offset_s: float = 0.0) -> Iterator[RawMessage]:
    """Raw messages of a bag in stamp order, skipping the first ``start_offset_s`` seconds of the recording.

    Latched topics (transient local) recorded before the offset are still yielded, at the offset, so that a
    replay started mid-bag has its static transforms.
    """
    if start_offset_s < 0:
        raise ValueError(f"start offset must be >= 0 s, got {start_offset_s}")
    latched = {t.name for t in recorded_topics(path).values() if t.transient_local}
    with Reader(Path(path)) as reader:
        wanted = set(topics) if topics is not None else None
        if wanted is not None:
            missing = wanted - {c.topic for c in reader.connections}
            if missing:
                raise ValueError(f"topics not in bag {path}: {sorted(missing)}; it has "
                                 f"{sorted({c.topic for c in reader.connections})}")
        connections = [c for c in reader.connections if wanted is None or c.topic in wanted]
        start_ns = reader.start_time + int(round(start_offset_s * NS_PER_S))
        for conn, stamp_ns, data in reader.messages(connections=connections):
            if stamp_ns < start_ns:
                if conn.topic in latched:
                    yield RawMessage(conn.topic, start_ns, bytes(data))
                continue
            yield RawMessage(conn.topic, stamp_ns, bytes(data))


def with_clock(messages: Iterable[RawMessage], *, clock_period_ns: int) -> Iterator[ClockTick | RawMessage]:
    """Interleave clock ticks: one at each message's stamp (before it) and every ``clock_period_ns`` in gaps."""
    if clock_period_ns <= 0:
        raise ValueError(f"clock period must be > 0 ns, got {clock_period_ns}")
    last_tick: int | None = None
    for msg in messages:
        if last_tick is not None:
            tick = last_tick + clock_period_ns
            while tick < msg.stamp_ns:
                yield ClockTick(tick)
                last_tick = tick
                tick += clock_period_ns
        if last_tick is None or msg.stamp_ns > last_tick:
            yield ClockTick(msg.stamp_ns)
            last_tick = msg.stamp_ns
        yield msg


class Pacer:
    """Maps bag time to wall time at a rate factor: bag stamp t plays at wall0 + (t - bag0) / rate.

    ``lag_s`` records how late each event was emitted (0 when on time), for the player's diagnostics and benchmark.
    """

    def __init__(self, *, rate: float, clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        if not rate > 0:
            raise ValueError(f"playback rate must be > 0, got {rate}")
        self.rate = rate
        self._clock = clock
        self._sleep = sleep
        self._origin: tuple[int, float] | None = None
        self.max_lag_s = 0.0

    def restart(self) -> None:
        """Forget the time origin (a new loop of the bag starts now)."""
        self._origin = None

    def wait_until(self, stamp_ns: int) -> float:
        """Sleep until bag time ``stamp_ns`` is due; returns how late it is (s, >= 0)."""
        now = self._clock()
        if self._origin is None:
            self._origin = (stamp_ns, now)
        bag0, wall0 = self._origin
        due = wall0 + (stamp_ns - bag0) / NS_PER_S / self.rate
        if due > now:
            self._sleep(due - now)
            return 0.0
        lag = now - due
        self.max_lag_s = max(self.max_lag_s, lag)
        return lag
