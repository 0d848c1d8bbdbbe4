"""Bag playback: raw messages in order with offsets and latched topics, clock interleaving, pacing, and a real
player node publishing a real bag over DDS."""

from __future__ import annotations

import threading
import time

import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore
from rosgraph_msgs.msg import Clock
from std_msgs.msg import String

from selfsup_motion_ros.data.playback import ClockTick, Pacer, RawMessage, raw_messages, recorded_topics, with_clock
from selfsup_motion_ros.nodes.player import BagPlayer

T0 = 1_700_000_000_000_000_000
MS = 1_000_000


def _qos(durability: QosDurability) -> Qos:
    zero = QosTime(0, 0)
    return Qos(QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE, durability, zero, zero, QosLiveliness.AUTOMATIC,
               zero, False)


@pytest.fixture(params=[StoragePlugin.MCAP, StoragePlugin.SQLITE3], ids=["mcap", "sqlite3"])
def chatter_bag(tmp_path, request):
    """A bag with /chatter every 50 ms for 0.5 s and one latched /tf_static-like /static at the start."""
    store = get_typestore(Stores.ROS2_JAZZY)
    string = store.types["std_msgs/msg/String"]
    path = tmp_path / "chatter"
    with Writer(path, version=9, storage_plugin=request.param) as writer:
        static = writer.add_connection("/static", "std_msgs/msg/String", typestore=store,
                                       offered_qos_profiles=[_qos(QosDurability.TRANSIENT_LOCAL)])
        chatter = writer.add_connection("/chatter", "std_msgs/msg/String", typestore=store)
        writer.write(static, T0, store.serialize_cdr(string(data="static"), "std_msgs/msg/String"))
        for i in range(10):
            writer.write(chatter, T0 + i * 50 * MS, store.serialize_cdr(string(data=f"m{i}"), "std_msgs/msg/String"))
    return path


def test_recorded_qos_marks_latched_topics(chatter_bag):
    topics = recorded_topics(chatter_bag)
    assert topics["/static"].transient_local and not topics["/chatter"].transient_local
    assert topics["/chatter"].msgtype == "std_msgs/msg/String"


def test_raw_messages_in_order_with_offset_keeps_latched(chatter_bag):
    store = get_typestore(Stores.ROS2_JAZZY)
    msgs = list(raw_messages(chatter_bag, start_offset_s=0.2))
    assert msgs[0].topic == "/static" and msgs[0].stamp_ns == T0 + 200 * MS
    texts = [store.deserialize_cdr(m.data, "std_msgs/msg/String").data for m in msgs[1:]]
    assert texts == [f"m{i}" for i in range(4, 10)]
    with pytest.raises(ValueError, match="not in bag"):
        list(raw_messages(chatter_bag, topics=["/nope"]))
    with pytest.raises(ValueError, match="start offset"):
        list(raw_messages(chatter_bag, start_offset_s=-1.0))


def test_clock_ticks_fill_gaps_and_precede_messages():
    msgs = [RawMessage("/a", 0, b""), RawMessage("/a", 25 * MS, b""), RawMessage("/b", 25 * MS, b"")]
    events = list(with_clock(msgs, clock_period_ns=10 * MS))
    ticks = [e.stamp_ns // MS for e in events if isinstance(e, ClockTick)]
    assert ticks == [0, 10, 20, 25]
    assert [type(e).__name__ for e in events] == ["ClockTick", "RawMessage", "ClockTick", "ClockTick", "ClockTick",
                                                  "RawMessage", "RawMessage"]


def test_pacer_sleeps_by_rate_and_reports_lag():
    now = [100.0]
    slept = []

    def sleep(s):
        slept.append(s)
        now[0] += s

    pacer = Pacer(rate=2.0, clock=lambda: now[0], sleep=sleep)
    assert pacer.wait_until(T0) == 0.0
    pacer.wait_until(T0 + 1_000 * MS)  # 1 s of bag time at 2x = 0.5 s of wall time
    assert slept == [pytest.approx(0.5)]
    now[0] += 1.0  # the caller fell 1 s behind
    assert pacer.wait_until(T0 + 1_500 * MS) == pytest.approx(0.75)
    with pytest.raises(ValueError, match="rate"):
        Pacer(rate=0.0)


def test_player_node_publishes_the_bag_over_dds(ros_context, chatter_bag):
    listener = Node("playback_listener", context=ros_context)
    received, clocks = [], []
    reliable = QoSProfile(depth=20, reliability=ReliabilityPolicy.RELIABLE)
    listener.create_subscription(String, "/chatter", lambda m: received.append(m.data), reliable)
    listener.create_subscription(Clock, "/clock", lambda m: clocks.append(m.clock.sec * 10**9 + m.clock.nanosec),
                                 10)
    player = BagPlayer(chatter_bag, rate=1.0, clock_hz=100.0, delay_s=0.0, context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(listener)
    executor.add_node(player)
    deadline = time.monotonic() + 10
    while player.count_subscribers("/chatter") == 0 and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    result = {}
    worker = threading.Thread(target=lambda: result.setdefault("stats", player.play()))
    started = time.monotonic()
    worker.start()
    while (worker.is_alive() or len(received) < 10) and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.02)
    worker.join()
    elapsed = time.monotonic() - started

    # A subscriber that joins after playback still gets the latched topic.
    late = []
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    listener.create_subscription(String, "/static", lambda m: late.append(m.data), latched)
    deadline = time.monotonic() + 5
    while not late and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    executor.shutdown()
    player.destroy_node()
    listener.destroy_node()

    assert received == [f"m{i}" for i in range(10)]
    assert result["stats"].messages == 11
    assert elapsed >= 0.45, "a 0.45 s recording played faster than real time"
    assert clocks == sorted(clocks) and clocks[0] == T0 and clocks[-1] == T0 + 450 * MS
    assert late == ["static"]


def test_player_duration_stops_after_that_much_bag_time(ros_context, chatter_bag):
    player = BagPlayer(chatter_bag, rate=4.0, clock_hz=0.0, delay_s=0.0, duration=0.2, context=ros_context)
    stats = player.play()
    player.destroy_node()
    assert stats.messages == 1 + 5  # /static at T0, then /chatter at 0, 50, ..., 200 ms
    with pytest.raises(ValueError, match="duration must be >= 0, got -1.0"):
        BagPlayer(chatter_bag, duration=-1.0, context=ros_context)


def test_player_loops_the_given_number_of_passes(ros_context, chatter_bag):
    player = BagPlayer(chatter_bag, rate=8.0, clock_hz=0.0, delay_s=0.0, loop=True, passes=3, context=ros_context)
    stats = player.play()
    player.destroy_node()
    assert (stats.loops, stats.messages) == (3, 3 * 11)  # 10 /chatter and one /static per pass
    with pytest.raises(ValueError, match="passes must be >= 0, got -1"):
        BagPlayer(chatter_bag, loop=True, passes=-1, context=ros_context)


def _long_chatter_bag(path, messages: int = 200):
    """/chatter every 25 ms with 2 kB payloads: an MCAP of several chunks."""
    store = get_typestore(Stores.ROS2_JAZZY)
    string = store.types["std_msgs/msg/String"]
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        chatter = writer.add_connection("/chatter", "std_msgs/msg/String", typestore=store)
        for i in range(messages):
            writer.write(chatter, T0 + i * 25 * MS, store.serialize_cdr(string(data="x" * 2000 + str(i)),
                                                                        "std_msgs/msg/String"))
    return path


def test_unreadable_bags_and_bad_settings_are_one_line_errors_before_playing(ros_context, chatter_bag, tmp_path):
    not_a_bag = tmp_path / "notes.txt"
    not_a_bag.write_text("not a bag")
    with pytest.raises(ValueError, match="cannot read bag .*notes.txt"):
        BagPlayer(not_a_bag, context=ros_context)
    truncated = _long_chatter_bag(tmp_path / "truncated")
    mcap = next(truncated.glob("*.mcap"))
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 2])
    with pytest.raises(ValueError, match="cannot read bag"):
        BagPlayer(truncated, context=ros_context)
    with pytest.raises(ValueError, match="no bag at"):
        BagPlayer(tmp_path / "missing", context=ros_context)
    for rate in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="rate must be > 0, got"):
            BagPlayer(chatter_bag, rate=rate, context=ros_context)
    with pytest.raises(ValueError, match=r"start offset 3.0 s is past the end .*\(0.5 s long\)"):
        BagPlayer(chatter_bag, start_offset=3.0, context=ros_context)


def test_messages_lost_to_a_damaged_chunk_are_counted(ros_context, tmp_path):
    bag = _long_chatter_bag(tmp_path / "damaged")
    mcap = next(bag.glob("*.mcap"))
    data = bytearray(mcap.read_bytes())
    middle = len(data) // 2
    data[middle:middle + 65536] = bytes(range(256)) * 256  # 64 KiB of garbage mid-file, index intact
    mcap.write_bytes(bytes(data))
    player = BagPlayer(bag, rate=20.0, clock_hz=0.0, delay_s=0.0, context=ros_context)
    stats = player.play()
    player.destroy_node()
    assert 0 < stats.messages < 200 and stats.skipped > 0
    assert stats.messages + stats.skipped == 200 or stats.error is not None


@pytest.mark.flaky(reruns=2)  # a real rclpy process on a loaded 2-core machine, like the other node graph tests
def test_sigint_stops_play_cleanly(tmp_path):
    """SIGINT mid-bag: playback stops between messages, rc 0, no traceback or abort (a fresh process, not a fork)."""
    import os
    import signal
    import subprocess
    import sys

    bag = _long_chatter_bag(tmp_path / "long", messages=400)  # 10 s
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    child = subprocess.Popen([sys.executable, "-m", "selfsup_motion_ros.cli", "play", str(bag), "--delay", "0"],
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    try:
        lines = []
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            line = child.stdout.readline()
            lines.append(line)
            if "playing" in line or not line:
                break
        time.sleep(1.0)
        child.send_signal(signal.SIGINT)
        rest, _ = child.communicate(timeout=30)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    output = "".join(lines) + rest
    assert child.returncode == 0, output
    assert "stopped by a signal" in output and "Traceback" not in output and "terminate called" not in output
