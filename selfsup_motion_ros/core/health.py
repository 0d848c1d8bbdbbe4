"""What a node reports about itself: input rates, latencies and counters, gathered as plain key/value status.

Nodes publish a ``NodeHealth`` as diagnostic_msgs/DiagnosticArray (``adapters.diagnostics``); ``selfsup-motion
monitor`` prints it back.
"""

from __future__ import annotations

import threading
import time
import traceback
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


class Backoff:
    """A retry delay that doubles on every failure from ``initial_s`` up to ``max_s``, and starts over on success."""

    def __init__(self, *, initial_s: float, max_s: float) -> None:
        if not 0 < initial_s <= max_s:
            raise ValueError(f"back-off needs 0 < initial_s <= max_s, got {initial_s}, {max_s}")
        self._initial_s, self._max_s = initial_s, max_s
        self.next_s = initial_s  # the delay the next failure waits

    def failed(self) -> float:
        """The delay to wait after this failure [s]; the next one waits twice as long (at most ``max_s``)."""
        delay, self.next_s = self.next_s, min(2 * self.next_s, self._max_s)
        return delay

    def reset(self) -> None:
        self.next_s = self._initial_s


class SupervisedWorker:
    """A node's worker thread that survives its own bugs and bad items, and says so.

    ``target`` is the worker loop (it returns once ``stop`` is set). An exception out of it is counted by type,
    logged with its traceback the first time that type is raised at that place (one line after that), and the
    loop is started again after a back-off (1 s doubling to 10 s, reset after a minute without failure): the item
    in flight is lost, the worker keeps serving. ``level`` is ERROR while the thread is dead (never OK).

    A live thread can still be stuck: the node calls ``input_arrived`` for each input and ``produced`` for each
    output, and ``level`` is ERROR once input has waited ``stall_s`` seconds without any output (0 = no watchdog).
    """

    def __init__(self, name: str, target: Callable[[], None], *, stop, log: Callable[[str], None],
                 backoff_s: float = 1.0, max_backoff_s: float = 10.0, stall_s: float = 0.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if not stall_s >= 0:
            raise ValueError(f"{name}: stall_s must be >= 0 s (0 = no watchdog), got {stall_s}")
        self.name = name
        self._target, self._stop, self._log = target, stop, log
        self._backoff, self._clock = Backoff(initial_s=backoff_s, max_s=max_backoff_s), clock
        self._stall_s = stall_s
        self._waiting_since: float | None = None  # first input since the last output (monotonic s)
        self.errors: Counter[str] = Counter()
        self.restarts = 0
        self.last_error = ""
        self._logged: set[tuple[str, str, int]] = set()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self) -> None:
        self._thread.start()

    def join(self, timeout: float | None = None) -> None:
        self._thread.join(timeout)

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def input_arrived(self) -> None:
        """An input the worker should turn into output arrived (the watchdog starts from the first one)."""
        if self._waiting_since is None:
            self._waiting_since = self._clock()

    def produced(self) -> None:
        """The worker produced an output: the input so far is served."""
        self._waiting_since = None

    def waiting_s(self) -> float:
        """Seconds input has waited without any output (0 when none waits)."""
        since = self._waiting_since
        return 0.0 if since is None else max(0.0, self._clock() - since)

    def stalled(self) -> bool:
        """True when input has waited ``stall_s`` seconds without output (never without a watchdog)."""
        return self._stall_s > 0 and self.waiting_s() > self._stall_s

    def _run(self) -> None:
        while not self._stop.is_set():
            started = self._clock()
            try:
                self._target()
                return
            except Exception as err:  # noqa: BLE001 - the point: nothing may kill the worker silently
                kind = type(err).__name__
                self.errors[kind] += 1
                self.last_error = f"{kind}: {err}"
                frame = traceback.extract_tb(err.__traceback__)[-1]
                where = (kind, frame.filename, frame.lineno)
                if where in self._logged:
                    self._log(f"{self.name} failed again ({self.errors[kind]}x {kind} at {frame.filename}:"
                              f"{frame.lineno}): {err}; restarting")
                else:
                    self._logged.add(where)
                    self._log(f"{self.name} failed, restarting in {self._backoff.next_s:.0f} s:\n"
                              f"{traceback.format_exc()}")
            if self._clock() - started > 60.0:
                self._backoff.reset()
            self.restarts += 1
            self._stop.wait(self._backoff.failed())

    def values(self) -> dict[str, str]:
        """Diagnostics: restarts, errors by type and the last error."""
        out = {"worker_alive": str(self.alive).lower(), "worker_restarts": str(self.restarts),
               "worker_waiting_s": f"{self.waiting_s():.1f}"}
        out.update({f"worker_errors.{k}": str(v) for k, v in self.errors.items()})
        if self.last_error:
            out["worker_last_error"] = self.last_error[:200]
        return out

    def level(self, stopping: bool = False) -> int:
        """ERROR when the thread is not running or is stalled (unless the node is shutting down), WARN after a
        failure."""
        if (not self.alive or self.stalled()) and not stopping:
            return ERROR
        return WARN if self.errors else OK

    def problem(self) -> str:
        """Why ``level`` is ERROR, in words ("" when it is not)."""
        if not self.alive:
            return "worker not running"
        if self.stalled():
            return f"worker produced nothing for {self.waiting_s():.0f} s of input (stall_s {self._stall_s:g})"
        return ""
