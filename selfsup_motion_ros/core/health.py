"""What a node reports about itself: input rates, latencies and counters, gathered as plain key/value status.

Nodes publish a ``NodeHealth`` as diagnostic_msgs/DiagnosticArray (``adapters.diagnostics``); ``selfsup-motion
monitor`` prints it back.
"""

from __future__ import annotations

import time
from collections import Counter, deque
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

OK, WARN, ERROR, STALE = 0, 1, 2, 3  # diagnostic_msgs/DiagnosticStatus levels


class RateMeter:
    """Events per second over the last ``window_s`` seconds of a monotonic clock."""

    def __init__(self, *, window_s: float = 5.0, clock: Callable[[], float] = time.monotonic) -> None:
        if not window_s > 0:
            raise ValueError(f"rate window must be > 0 s, got {window_s}")
        self._window_s = window_s
        self._clock = clock
        self._stamps: deque[float] = deque()

    def tick(self) -> None:
        self._stamps.append(self._clock())
        self._trim()

    def rate_hz(self) -> float:
        self._trim()
        if len(self._stamps) < 2:
            return 0.0
        span = self._stamps[-1] - self._stamps[0]
        return (len(self._stamps) - 1) / span if span > 0 else 0.0

    def _trim(self) -> None:
        horizon = self._clock() - self._window_s
        while self._stamps and self._stamps[0] < horizon:
            self._stamps.popleft()


class LatencyStats:
    """Percentiles of the last ``size`` latencies (seconds)."""

    def __init__(self, *, size: int = 200) -> None:
        self._values: deque[float] = deque(maxlen=size)

    def add(self, seconds: float) -> None:
        self._values.append(float(seconds))

    def __len__(self) -> int:
        return len(self._values)

    def percentile(self, q: float) -> float:
        """The q-th percentile (0..100) in seconds; NaN before the first sample."""
        return float(np.percentile(np.fromiter(self._values, float), q)) if self._values else float("nan")


@dataclass
class NodeHealth:
    """One node's status: a level (OK/WARN/ERROR), a message, and named values (rates, counts, latencies)."""

    name: str
    hardware_id: str = ""
    level: int = OK
    message: str = "ok"
    values: dict[str, str] = field(default_factory=dict)


class RateLimitedWarnings:
    """Counts every rejected input by reason and lets a warning through at most once per ``period_s`` per reason."""

    def __init__(self, warn: Callable[[str], None], *, period_s: float = 5.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self._warn = warn
        self._period_s = period_s
        self._clock = clock
        self._last: dict[str, float] = {}
        self.counts: Counter[str] = Counter()

    def reject(self, reason: str, detail: str) -> None:
        """Count one rejected input under ``reason``; log ``detail`` unless this reason was logged recently."""
        self.counts[reason] += 1
        now = self._clock()
        last = self._last.get(reason)
        if last is None or now - last >= self._period_s:
            self._last[reason] = now
            self._warn(f"dropped input ({reason}, {self.counts[reason]} so far): {detail}")
