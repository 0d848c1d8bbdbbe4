"""RateBudget: the average rate reaches the limit under arrival jitter, never exceeds it, and bursts are bounded."""

from __future__ import annotations

import numpy as np
import pytest

from selfsup_motion_ros.core.rate_budget import RateBudget


def _let_through(arrivals_s: np.ndarray, rate_hz: float, burst: float = 2.0) -> int:
    budget = RateBudget(burst=burst)
    return sum(budget.allow(float(t), rate_hz) for t in arrivals_s)


def test_sweeps_at_the_limit_with_jitter_all_pass():
    # 10 Hz sweeps, +-5 ms jitter, limit 10 Hz: the gap rule this replaces drops every early one (about half).
    rng = np.random.default_rng(0)
    arrivals = np.arange(600) * 0.1 + rng.uniform(-0.005, 0.005, 600)
    assert _let_through(arrivals, 10.0) == 600
    gap_rule = 1 + int(np.sum(np.diff(arrivals) >= 0.1))
    assert gap_rule < 400


def test_faster_sweeps_are_held_to_the_limit_on_average():
    # 20 Hz sweeps under a 10 Hz limit: half of them, plus at most the bucket's start.
    arrivals = np.arange(400) * 0.05
    passed = _let_through(arrivals, 10.0)
    assert 200 <= passed <= 200 + 2
    # 20 s of sweeps at a limit of 2.5 Hz: 50 (+ the start).
    assert 50 <= _let_through(arrivals, 2.5) <= 52


def test_burst_bounds_back_to_back_items_and_no_limit_lets_all_through():
    budget = RateBudget(burst=2.0)
    assert [budget.allow(0.0, 1.0) for _ in range(4)] == [True, True, False, False]
    assert budget.allow(1.0, 1.0) and not budget.allow(1.0, 1.0)  # one token back after 1 s
    assert budget.allow(100.0, 1.0) and budget.allow(100.0, 1.0) and not budget.allow(100.0, 1.0)  # capped at 2
    assert all(budget.allow(100.0, 0.0) for _ in range(10))  # rate 0: no limit


def test_bad_burst_is_refused_with_its_value():
    with pytest.raises(ValueError, match="burst must be >= 1, got 0.5"):
        RateBudget(burst=0.5)
