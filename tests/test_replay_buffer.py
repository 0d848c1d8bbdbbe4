"""Replay buffer: bounds and eviction, persistence, wrong files, checksums, sampling, and real multi-process use."""

from __future__ import annotations

import os
import random
import signal
import sqlite3
import subprocess
import sys
import time

import numpy as np
import pytest

from selfsup_motion_ros.config import load_config
from selfsup_motion_ros.training.config import ReplayConfig
from selfsup_motion_ros.training.replay_buffer import ReplayBuffer, ReplayBufferError, sampling_probabilities

# Shared by the test process and the child processes: window i's bytes are a pure function of i and its size.
PAYLOAD_SRC = """
import numpy as np
def payload(i, size):
    return np.random.default_rng(i).bytes(size)
def size_of(i, big):
    return (200_000 + (i * 7919) % 800_000) if big else (1_000 + (i * 7919) % 60_000)
"""
exec(PAYLOAD_SRC)  # defines payload(), size_of() here exactly as in the children

WRITER_SRC = PAYLOAD_SRC + """
import sys
from selfsup_motion_ros.training.replay_buffer import ReplayBuffer
path, count, max_windows, big = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4] == "big"
buf = ReplayBuffer(path, max_windows=max_windows, max_bytes=1 << 30)
i = buf.latest_seq()
end = i + count
print("ready", flush=True)
while count < 0 or i < end:
    i += 1  # one writer: the next seq is i, so window_id == str(seq)
    buf.add(payload(i, size_of(i, big)), stamp_ns=i * 50_000_000, scene="scene-0001", window_id=str(i),
            info={"i": i})
buf.close()
print("done", flush=True)
"""

READER_SRC = PAYLOAD_SRC + """
import sys, time
from selfsup_motion_ros.training.replay_buffer import ReplayBuffer
buf = ReplayBuffer(sys.argv[1], readonly=True)
rng = np.random.default_rng(int(sys.argv[2]))
reads, last = 0, 0
deadline = time.monotonic() + 20.0
while time.monotonic() < deadline:
    latest = buf.latest_seq()
    assert latest >= last, (latest, last)
    last = latest
    n = min(4, len(buf))
    if n:
        for item in buf.sample(n, rng=rng, recency_fraction=0.5, half_life_windows=10.0):
            assert item.payload == payload(int(item.meta.window_id), item.meta.nbytes), item.meta
            reads += 1
    if last >= int(sys.argv[3]):
        break
print(f"reads={reads} last={last}", flush=True)
"""


def _spawn(src: str, *args: object) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", src, *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _wait_ready(proc: subprocess.Popen) -> None:
    line = proc.stdout.readline()
    assert line.strip() == "ready", (line, proc.stderr.read() if proc.poll() is not None else "")


def _fill(buf: ReplayBuffer, seqs: range, size: int = 100) -> None:
    for i in seqs:
        buf.add(payload(i, size), stamp_ns=i * 1000, scene="s", window_id=str(i))


def _check_whole(path) -> list[int]:
    """Open as the writer, check SQLite integrity and every window's bytes; return the stored seqs."""
    with sqlite3.connect(path) as raw:
        assert raw.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    with ReplayBuffer(path) as buf:
        metas = buf.metadata_since(0)
        stats = buf.stats()
        assert stats.count == len(metas) and stats.nbytes == sum(m.nbytes for m in metas)
        for meta in metas:
            item = buf.get(meta.seq)
            assert item.payload == payload(int(meta.window_id), meta.nbytes)
            assert meta.window_id == str(meta.seq) and meta.info == {"i": meta.seq}
    return [m.seq for m in metas]


def test_add_get_and_metadata(tmp_path):
    path = tmp_path / "buffer.sqlite"
    with ReplayBuffer(path, max_windows=10, max_bytes=10_000) as buf:
        assert buf.latest_seq() == 0 and len(buf) == 0
        seq = buf.add(b"abc", stamp_ns=1_700_000_000_123_456_789, scene="scene-0103", window_id="w7",
                      info={"sweeps": 21, "shape": [256, 256]})
        assert seq == 1
        assert buf.add(bytearray(b"defg"), stamp_ns=5, scene="scene-0103", window_id="w8") == 2
        item = buf.get(1)
        assert item.payload == b"abc"
        assert (item.meta.stamp_ns, item.meta.scene, item.meta.window_id, item.meta.nbytes) == (
            1_700_000_000_123_456_789, "scene-0103", "w7", 3)
        assert item.meta.info == {"sweeps": 21, "shape": [256, 256]}
        assert [m.seq for m in buf.metadata_since(0)] == [1, 2]
        assert [m.window_id for m in buf.metadata_since(1)] == ["w8"]
        assert buf.metadata_since(0, limit=1)[0].seq == 1
        stats = buf.stats()
        assert (stats.count, stats.nbytes, stats.latest_seq, stats.total_inserted, stats.total_evicted) == (
            2, 7, 2, 2, 0)
        assert stats.oldest_stamp_ns == 5 and stats.newest_stamp_ns == 1_700_000_000_123_456_789
        assert stats.fill_windows == pytest.approx(0.2) and stats.fill_bytes == pytest.approx(7e-4)
        with pytest.raises(KeyError, match="seq 99"):
            buf.get(99)


def test_open_from_config_section(tmp_path):
    config = load_config(overrides={"replay": {"path": str(tmp_path / "r" / "buffer.sqlite"), "max_windows": 3,
                                               "max_bytes": 1000, "synchronous": "FULL"}})
    with ReplayBuffer.from_config(config.replay) as buf:
        _fill(buf, range(1, 5))
        assert [m.seq for m in buf.metadata_since(0)] == [2, 3, 4]
    with ReplayBuffer.from_config(config.replay, readonly=True) as reader:
        assert reader.stats().max_bytes == 1000 and reader.readonly
    with pytest.raises(ValueError, match="replay.max_windows: expected an integer"):
        load_config(overrides={"replay": {"max_windows": "many"}})


def test_bad_inputs(tmp_path):
    path = tmp_path / "buffer.sqlite"
    with pytest.raises(ValueError, match="needs max_windows and max_bytes"):
        ReplayBuffer(path)
    with pytest.raises(ValueError, match="max_windows must be a positive integer, got 0"):
        ReplayBuffer(path, max_windows=0, max_bytes=10)
    with pytest.raises(ValueError, match="synchronous"):
        ReplayBuffer(path, max_windows=1, max_bytes=10, synchronous="OFF")
    with pytest.raises(FileNotFoundError, match="replay buffer not found"):
        ReplayBuffer(tmp_path / "missing.sqlite", readonly=True)
    with ReplayBuffer(path, max_windows=4, max_bytes=100) as buf:
        with pytest.raises(ValueError, match="payload must be bytes, got str"):
            buf.add("text", stamp_ns=1, scene="s", window_id="w")
        with pytest.raises(ValueError, match="stamp_ns must be a non-negative integer"):
            buf.add(b"x", stamp_ns=-1, scene="s", window_id="w")
        with pytest.raises(ValueError, match="scene must be a non-empty string"):
            buf.add(b"x", stamp_ns=1, scene="", window_id="w")
        with pytest.raises(ValueError, match="info must be JSON-serialisable"):
            buf.add(b"x", stamp_ns=1, scene="s", window_id="w", info={"bad": float("nan")})
        with pytest.raises(ValueError, match="101 bytes, more than the buffer's max_bytes=100"):
            buf.add(b"x" * 101, stamp_ns=1, scene="s", window_id="w")
        with pytest.raises(ValueError, match="empty replay buffer"):
            buf.sample(1, rng=np.random.default_rng(0))
        buf.add(b"x", stamp_ns=1, scene="s", window_id="w")
        with pytest.raises(ValueError, match="cannot sample 2 windows without replacement from 1"):
            buf.sample(2, rng=np.random.default_rng(0))
        with pytest.raises(ValueError, match="needs half_life_windows > 0"):
            buf.sample(1, rng=np.random.default_rng(0), recency_fraction=0.5)
        assert len(buf) == 1  # failed adds left nothing behind
    with pytest.raises(ValueError, match="takes no bounds"):
        ReplayBuffer(path, readonly=True, max_windows=3)
    with ReplayBuffer(path, readonly=True) as reader:
        with pytest.raises(ReplayBufferError, match="read-only"):
            reader.add(b"x", stamp_ns=1, scene="s", window_id="w")
    with pytest.raises(ValueError, match="recency_fraction must be in"):
        ReplayConfig(recency_fraction=1.5)


def test_eviction_by_count_oldest_first(tmp_path):
    with ReplayBuffer(tmp_path / "b.sqlite", max_windows=5, max_bytes=1 << 20) as buf:
        _fill(buf, range(1, 13))
        assert [m.seq for m in buf.metadata_since(0)] == [8, 9, 10, 11, 12]
        stats = buf.stats()
        assert (stats.count, stats.total_inserted, stats.total_evicted, stats.fill_windows) == (5, 12, 7, 1.0)
        assert stats.oldest_stamp_ns == 8000
        with pytest.raises(KeyError):
            buf.get(7)


def test_eviction_by_bytes(tmp_path):
    with ReplayBuffer(tmp_path / "b.sqlite", max_windows=100, max_bytes=1000) as buf:
        _fill(buf, range(1, 5), size=300)  # 4 x 300 B > 1000 B: the 4th insert evicts window 1
        assert [m.seq for m in buf.metadata_since(0)] == [2, 3, 4]
        buf.add(b"y" * 900, stamp_ns=9, scene="s", window_id="big")  # needs 900 + 900 - 1000 = 800 B freed
        metas = buf.metadata_since(0)
        assert [m.window_id for m in metas] == ["big"]
        stats = buf.stats()
        assert (stats.nbytes, stats.total_evicted, stats.fill_bytes) == (900, 4, 0.9)


def test_restart_persistence_and_bound_change(tmp_path):
    path = tmp_path / "b.sqlite"
    with ReplayBuffer(path, max_windows=4, max_bytes=1 << 20) as buf:
        _fill(buf, range(1, 7))
    with ReplayBuffer(path) as buf:  # bounds come from the file
        assert buf.stats().max_windows == 4
        assert [m.seq for m in buf.metadata_since(0)] == [3, 4, 5, 6]
        assert buf.get(6).payload == payload(6, 100)
        assert buf.add(b"z", stamp_ns=1, scene="s", window_id="after") == 7  # seq continues, never reused
    with ReplayBuffer(path, max_windows=2, max_bytes=1 << 20) as buf:  # a smaller bound applies on the next insert
        buf.add(b"z", stamp_ns=2, scene="s", window_id="after2")
        assert [m.seq for m in buf.metadata_since(0)] == [7, 8]
        assert buf.stats().total_evicted == 6
    with ReplayBuffer(path, readonly=True) as reader:
        assert reader.stats().max_windows == 2 and reader.latest_seq() == 8


def test_wrong_files_are_refused(tmp_path):
    text = tmp_path / "notes.txt"
    text.write_text("not a database at all\n" * 200)
    with pytest.raises(ReplayBufferError, match="is not a replay buffer: file is not a database"):
        ReplayBuffer(text, max_windows=1, max_bytes=1)

    foreign = tmp_path / "bag.db3"  # a rosbag2-like SQLite file must be refused and left untouched
    with sqlite3.connect(foreign) as raw:
        raw.execute("CREATE TABLE topics (id INTEGER PRIMARY KEY, name TEXT)")
    before = foreign.read_bytes()
    with pytest.raises(ReplayBufferError, match=r"no 'meta' table, tables \['topics'\]"):
        ReplayBuffer(foreign, max_windows=1, max_bytes=1)
    assert foreign.read_bytes() == before

    other = tmp_path / "other.sqlite"
    with sqlite3.connect(other) as raw:
        raw.execute("CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)")
        raw.execute("INSERT INTO meta VALUES ('format', 'someone.else')")
    with pytest.raises(ReplayBufferError, match="format 'someone.else'"):
        ReplayBuffer(other, readonly=True)

    odd = tmp_path / "odd.sqlite"  # a 'meta' table of another shape
    with sqlite3.connect(odd) as raw:
        raw.execute("CREATE TABLE meta (name TEXT)")
    with pytest.raises(ReplayBufferError, match="is not a replay buffer: no such column"):
        ReplayBuffer(odd, readonly=True)

    future = tmp_path / "future.sqlite"
    ReplayBuffer(future, max_windows=1, max_bytes=10).close()
    with sqlite3.connect(future) as raw:
        raw.execute("UPDATE meta SET value = '99' WHERE key = 'schema_version'")
    with pytest.raises(ReplayBufferError, match="schema version '99', this code reads version 1"):
        ReplayBuffer(future)


def test_corrupt_blob_fails_checksum(tmp_path):
    path = tmp_path / "b.sqlite"
    with ReplayBuffer(path, max_windows=10, max_bytes=1 << 20) as buf:
        _fill(buf, range(1, 4))
    with sqlite3.connect(path) as raw:  # damage below the buffer's API, as a bad disk or copy would
        raw.execute("UPDATE blobs SET payload = zeroblob(100) WHERE seq = 2")
    with ReplayBuffer(path, readonly=True) as buf:
        assert buf.get(1).payload == payload(1, 100)
        with pytest.raises(ReplayBufferError, match=r"window seq 2 \(s/2\) fails its checksum"):
            buf.get(2)


def test_sampling_after_rows_deleted_from_outside(tmp_path):
    path = tmp_path / "b.sqlite"
    with ReplayBuffer(path, max_windows=10, max_bytes=1 << 20) as buf:
        _fill(buf, range(1, 5))
    with sqlite3.connect(path) as raw:  # a gap in the ids, which the buffer itself never makes
        raw.execute("DELETE FROM windows WHERE seq = 2")
        raw.execute("DELETE FROM blobs WHERE seq = 2")
    with ReplayBuffer(path, readonly=True) as buf:
        picked = buf.sample(3, rng=np.random.default_rng(0), recency_fraction=1.0, half_life_windows=1.0)
        assert sorted(item.meta.seq for item in picked) == [1, 3, 4]
        with pytest.raises(ValueError, match="without replacement from 3"):
            buf.sample(4, rng=np.random.default_rng(0))


def test_sampling_probabilities_hand_computed():
    seqs = np.array([1, 2, 3])
    # half-life 1 window: weights 1/4, 1/2, 1 for ages 2, 1, 0.
    np.testing.assert_allclose(sampling_probabilities(seqs, recency_fraction=1.0, half_life_windows=1.0),
                               [1 / 7, 2 / 7, 4 / 7])
    np.testing.assert_allclose(sampling_probabilities(seqs, recency_fraction=0.5, half_life_windows=1.0),
                               [0.5 / 3 + 0.5 / 7, 0.5 / 3 + 1 / 7, 0.5 / 3 + 2 / 7])
    np.testing.assert_allclose(sampling_probabilities(seqs, recency_fraction=0.0, half_life_windows=None),
                               [1 / 3] * 3)
    with pytest.raises(ValueError, match="non-empty"):
        sampling_probabilities(np.array([], dtype=np.int64), recency_fraction=0.0, half_life_windows=None)


def test_recency_sampling_favours_new_windows(tmp_path):
    with ReplayBuffer(tmp_path / "b.sqlite", max_windows=2000, max_bytes=1 << 24) as buf:
        _fill(buf, range(1, 1001), size=16)
        newest = 1000

        def share_of_newest_100(**kwargs) -> float:
            items = buf.sample(4000, rng=np.random.default_rng(7), replace=True, **kwargs)
            return float(np.mean([item.meta.seq > newest - 100 for item in items]))

        # Half-life 100 windows: the newest 100 carry (1 - 2^-1) / (1 - 2^-10) = 0.5005 of the recency weight;
        # uniform gives 0.1. The binomial sd at n = 4000 is <= 0.008, so the bands cannot overlap by chance.
        assert 0.46 < share_of_newest_100(recency_fraction=1.0, half_life_windows=100.0) < 0.54
        assert 0.26 < share_of_newest_100(recency_fraction=0.5, half_life_windows=100.0) < 0.34
        assert 0.07 < share_of_newest_100() < 0.13

        picked = buf.sample(50, rng=np.random.default_rng(1), recency_fraction=0.5, half_life_windows=10.0)
        assert len({item.meta.seq for item in picked}) == 50  # without replacement
        assert all(item.payload == payload(item.meta.seq, 16) for item in picked)


def test_held_back_windows_are_never_sampled_and_the_newest_are_scored(tmp_path):
    with ReplayBuffer(tmp_path / "b.sqlite", max_windows=15, max_bytes=1 << 24) as buf:
        _fill(buf, range(1, 21), size=16)  # seqs 6..20 stay after eviction
        drawn = buf.sample(500, rng=np.random.default_rng(3), replace=True, held_back_every=4)
        assert {item.meta.seq for item in drawn} == {6, 7, 9, 10, 11, 13, 14, 15, 17, 18, 19}
        assert buf.count_held_back(4) == 4  # 8, 12, 16, 20
        held = buf.newest_held_back(3, every=4)
        assert [item.meta.seq for item in held] == [20, 16, 12]
        assert all(item.payload == payload(item.meta.seq, 16) for item in held)
        assert [item.meta.seq for item in buf.newest_held_back(10, every=4)] == [20, 16, 12, 8]
        with pytest.raises(ValueError, match="held back"):
            buf.sample(12, rng=np.random.default_rng(0), held_back_every=4)  # 11 to draw from
        for bad in (1, -2, 2.5):
            with pytest.raises(ValueError, match="held_back_every"):
                buf.sample(1, rng=np.random.default_rng(0), held_back_every=bad)
        with pytest.raises(ValueError, match="every"):
            buf.newest_held_back(1, every=1)


def test_concurrent_writer_and_reader_processes(tmp_path):
    path = tmp_path / "b.sqlite"
    total = 150
    writer = _spawn(WRITER_SRC, path, total, 30, "small")
    try:
        _wait_ready(writer)
        other_reader = _spawn(READER_SRC, path, 1, total)
        rng = np.random.default_rng(0)
        reads, last = 0, 0
        with ReplayBuffer(path, readonly=True) as buf:
            while writer.poll() is None or reads == 0:
                latest = buf.latest_seq()
                assert latest >= last
                last = latest
                stats = buf.stats()
                assert stats.count <= 30
                if stats.count == 0:
                    continue
                for item in buf.sample(min(4, stats.count), rng=rng):
                    assert item.payload == payload(int(item.meta.window_id), item.meta.nbytes)
                    reads += 1
            assert buf.latest_seq() == total and len(buf) == 30
        out, err = other_reader.communicate(timeout=30)
        assert other_reader.returncode == 0, err
        other_reads = int(out.split()[0].split("=")[1])
        assert other_reads > 0 and reads > 0
    finally:
        writer.kill()
        writer.wait()
    assert writer.returncode == 0, writer.stderr.read()


def test_kill_9_mid_write_leaves_only_whole_windows(tmp_path):
    path = tmp_path / "b.sqlite"
    delays = random.Random(1234)
    latest = 0
    for _ in range(3):
        writer = _spawn(WRITER_SRC, path, -1, 12, "big")  # ~0.2-1 MB windows, forever, evicting past 12
        _wait_ready(writer)
        time.sleep(delays.uniform(0.15, 0.5))
        os.kill(writer.pid, signal.SIGKILL)
        writer.wait()
        assert writer.returncode == -signal.SIGKILL
        seqs = _check_whole(path)
        assert seqs, "the writer inserted nothing before the kill"
        assert seqs == list(range(seqs[0], seqs[-1] + 1)) and len(seqs) <= 12
        assert seqs[-1] >= latest
        latest = seqs[-1]
    with ReplayBuffer(path) as buf:  # and it keeps working
        seq = buf.add(payload(latest + 1, 1000), stamp_ns=1, scene="scene-0001", window_id=str(latest + 1),
                      info={"i": latest + 1})
        assert seq == latest + 1
    assert _check_whole(path)[-1] == latest + 1
