"""Node health bookkeeping: rates, latency percentiles, rate-limited warnings with counts."""

from __future__ import annotations

import math
import time

import pytest

from selfsup_motion_ros.core.health import LatencyStats, RateLimitedWarnings, RateMeter


def test_rate_meter_over_its_window():
    now = [0.0]
    meter = RateMeter(window_s=1.0, clock=lambda: now[0])
    for _ in range(11):
        meter.tick()
        now[0] += 0.1
    assert meter.rate_hz() == pytest.approx(10.0)
    now[0] += 5.0
    assert meter.rate_hz() == 0.0
    with pytest.raises(ValueError, match="rate window"):
        RateMeter(window_s=0.0)


def test_latency_percentiles():
    stats = LatencyStats(size=100)
    assert math.isnan(stats.percentile(50))
    for ms in range(1, 101):
        stats.add(ms / 1000)
    assert stats.percentile(50) == pytest.approx(0.0505)
    assert stats.percentile(95) == pytest.approx(0.09505)


def test_warnings_are_rate_limited_but_all_counted():
    now = [0.0]
    logged = []
    warnings = RateLimitedWarnings(logged.append, period_s=5.0, clock=lambda: now[0])
    for _ in range(3):
        warnings.reject("malformed_pointcloud2", "data length 10 != 16")
    now[0] = 6.0
    warnings.reject("malformed_pointcloud2", "again")
    warnings.reject("image_size_mismatch", "cam_front 800x450 vs 1600x900")
    assert warnings.counts == {"malformed_pointcloud2": 4, "image_size_mismatch": 1}
    assert len(logged) == 3 and "4 so far" in logged[1]


def test_supervised_worker_survives_failures_counts_them_and_logs_each_place_once():
    import threading

    from selfsup_motion_ros.core.health import ERROR, WARN, SupervisedWorker

    stop, calls, logs = threading.Event(), [], []

    def loop():
        calls.append(1)
        if len(calls) <= 3:
            raise RuntimeError(f"bad item {len(calls)}")
        stop.wait()  # the healthy loop: runs until the node stops

    worker = SupervisedWorker("test-worker", loop, stop=stop, log=logs.append, backoff_s=0.01, max_backoff_s=0.02)
    worker.start()
    deadline = time.monotonic() + 5.0
    while len(calls) < 4 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert len(calls) == 4 and worker.alive
    assert worker.errors["RuntimeError"] == 3 and worker.restarts == 3
    assert "Traceback" in logs[0] and all("Traceback" not in line for line in logs[1:]) and len(logs) == 3
    assert worker.level() == WARN and worker.values()["worker_errors.RuntimeError"] == "3"
    stop.set()
    worker.join(timeout=2.0)
    assert not worker.alive and worker.level(stopping=True) == WARN and worker.level() == ERROR


def test_supervised_worker_that_stops_producing_is_an_error_after_its_stall_time():
    import threading

    from selfsup_motion_ros.core.health import ERROR, OK, SupervisedWorker

    now = [100.0]
    stop = threading.Event()
    worker = SupervisedWorker("test-worker", stop.wait, stop=stop, log=lambda _: None, stall_s=5.0,
                              clock=lambda: now[0])
    worker.start()
    assert worker.level() == OK and worker.waiting_s() == 0.0
    worker.input_arrived()
    now[0] += 3.0
    worker.input_arrived()  # more input does not restart the clock: the first unserved input counts
    now[0] += 1.0
    assert worker.level() == OK and worker.values()["worker_waiting_s"] == "4.0"
    now[0] += 1.5
    assert worker.stalled() and worker.level() == ERROR
    assert worker.problem() == "worker produced nothing for 6 s of input (stall_s 5)"
    worker.produced()
    assert worker.level() == OK and worker.problem() == ""
    now[0] += 60.0  # no input, no stall: an idle node is healthy
    assert worker.level() == OK
    silent = SupervisedWorker("no-watchdog", stop.wait, stop=stop, log=lambda _: None, clock=lambda: now[0])
    silent.input_arrived()
    now[0] += 1e6
    assert not silent.stalled()
    with pytest.raises(ValueError, match="stall_s must be >= 0"):
        SupervisedWorker("bad", stop.wait, stop=stop, log=lambda _: None, stall_s=-1.0)
    stop.set()
    worker.join(timeout=2.0)


def test_backoff_doubles_to_its_cap_and_starts_over_on_success():
    from selfsup_motion_ros.core.health import Backoff

    backoff = Backoff(initial_s=1.0, max_s=5.0)
    assert [backoff.failed() for _ in range(5)] == [1.0, 2.0, 4.0, 5.0, 5.0]
    backoff.reset()
    assert backoff.failed() == 1.0 and backoff.next_s == 2.0
    with pytest.raises(ValueError, match="0 < initial_s <= max_s"):
        Backoff(initial_s=2.0, max_s=1.0)
