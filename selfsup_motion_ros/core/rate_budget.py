"""A rate limit that sensor jitter does not halve.

Dropping every sweep that comes sooner than ``1 / rate`` after the last prediction halves the output when sweeps
arrive at about that rate: a sweep a millisecond early is dropped and the next one is a whole period late
(measured in the online system: 945 predictions from 1,798 sweeps arriving at 10 Hz under a 10 Hz limit). A token
bucket lets the average reach the limit and absorbs the jitter: it fills at ``rate`` tokens per second up to
``burst`` and each item let through takes one token.
"""

from __future__ import annotations

from selfsup_motion_ros.core.checks import require


class RateBudget:
    """Lets items through at no more than a (changing) rate on average, at most ``burst`` of them back to back.

    Args:
        burst: tokens the bucket holds (>= 1); it starts full.
    """

    def __init__(self, *, burst: float = 2.0) -> None:
        require("", ">= 1", burst=burst)
        self.burst = burst
        self._tokens = burst
        self._at_s: float | None = None

    def allow(self, now_s: float, rate_hz: float) -> bool:
        """Whether an item at ``now_s`` (monotonic time [s]) may go at ``rate_hz`` on average (<= 0: no limit);
        an item let through takes a token."""
        if rate_hz <= 0:
            return True
        if self._at_s is not None:
            self._tokens = min(self.burst, self._tokens + max(now_s - self._at_s, 0.0) * rate_hz)
        self._at_s = now_s
        if self._tokens < 1.0:
            return False
        self._tokens -= 1.0
        return True
