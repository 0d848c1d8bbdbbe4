"""Replay buffer throughput: insert and sample ~1 MB windows, against naive stores measured in the same run.

Baselines, each bounded and evicting oldest-first like the buffer:
  files+json  one file per window plus a JSON index rewritten (tmp + rename) on every insert; sampling re-reads the
              index (the writer is another process) and the chosen files;
  sqlite-full one table with the blob inline, rollback journal (no WAL), synchronous=FULL; sampling with
              ``ORDER BY random() LIMIT k``.
A second part samples from a buffer of many small windows (default 10k), where the naive ways read every blob.

    python bench/bench_replay_buffer.py [--windows 180] [--window-mb 1.0] [--rounds 3] [--index-rows 10000]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sqlite3
import tempfile
import time
from pathlib import Path

import numpy as np

from selfsup_motion_ros.training.replay_buffer import ReplayBuffer


class FilesJsonStore:
    """One file per window + a JSON index rewritten atomically per insert (the naive baseline)."""

    def __init__(self, root: Path, *, max_windows: int) -> None:
        self.root, self.max_windows = root, max_windows
        root.mkdir(parents=True)
        self.index_path = root / "index.json"
        self.index: list[dict] = []
        self.next_seq = 1

    def add(self, payload: bytes, *, stamp_ns: int) -> None:
        name = f"{self.next_seq:08d}.bin"
        (self.root / name).write_bytes(payload)
        self.index.append({"seq": self.next_seq, "stamp_ns": stamp_ns, "file": name, "nbytes": len(payload)})
        self.next_seq += 1
        while len(self.index) > self.max_windows:
            (self.root / self.index.pop(0)["file"]).unlink()
        tmp = self.index_path.with_suffix(".tmp")
        tmp.write_text(json.dumps(self.index))
        os.replace(tmp, self.index_path)

    def sample(self, n: int, rng: np.random.Generator) -> list[bytes]:
        index = json.loads(self.index_path.read_text())
        picks = rng.choice(len(index), size=n, replace=False)
        return [(self.root / index[i]["file"]).read_bytes() for i in picks]


class SqliteFullStore:
    """Blob inline in one table, rollback journal, synchronous=FULL (the other baseline)."""

    def __init__(self, path: Path, *, max_windows: int) -> None:
        self.max_windows = max_windows
        self.conn = sqlite3.connect(path, isolation_level=None)
        self.conn.execute("PRAGMA journal_mode=DELETE")
        self.conn.execute("PRAGMA synchronous=FULL")
        self.conn.execute("CREATE TABLE w (seq INTEGER PRIMARY KEY AUTOINCREMENT, stamp_ns INTEGER, payload BLOB)")

    def add(self, payload: bytes, *, stamp_ns: int) -> None:
        self.conn.execute("BEGIN IMMEDIATE")
        self.conn.execute("INSERT INTO w (stamp_ns, payload) VALUES (?, ?)", (stamp_ns, payload))
        self.conn.execute("DELETE FROM w WHERE seq <= (SELECT MAX(seq) FROM w) - ?", (self.max_windows,))
        self.conn.execute("COMMIT")

    def fill(self, payloads: list[bytes], count: int) -> None:
        """Bulk load in one transaction (filling is not what is measured; count fsyncs would take minutes)."""
        self.conn.execute("BEGIN")
        self.conn.executemany("INSERT INTO w (stamp_ns, payload) VALUES (?, ?)",
                              ((i, payloads[i % len(payloads)]) for i in range(count)))
        self.conn.execute("COMMIT")

    def sample(self, n: int, rng: np.random.Generator) -> list[bytes]:
        return [row[0] for row in self.conn.execute("SELECT payload FROM w ORDER BY random() LIMIT ?", (n,))]

    def close(self) -> None:
        self.conn.close()


class BufferStore:
    """The ReplayBuffer behind the same two calls."""

    def __init__(self, path: Path, *, max_windows: int, synchronous: str = "NORMAL") -> None:
        self.buf = ReplayBuffer(path, max_windows=max_windows, max_bytes=1 << 40, synchronous=synchronous)
        self.count = 0

    def add(self, payload: bytes, *, stamp_ns: int) -> None:
        self.count += 1
        self.buf.add(payload, stamp_ns=stamp_ns, scene="bench", window_id=str(self.count))

    def sample(self, n: int, rng: np.random.Generator) -> list[bytes]:
        return [item.payload for item in self.buf.sample(n, rng=rng, recency_fraction=0.5, half_life_windows=50.0)]

    def close(self) -> None:
        self.buf.close()


def _time_inserts(store, payloads: list[bytes], count: int) -> float:
    start = time.perf_counter()
    for i in range(count):
        store.add(payloads[i % len(payloads)], stamp_ns=i * 50_000_000)
    return time.perf_counter() - start


def _time_samples(store, *, batches: int, batch_size: int, seed: int = 0) -> float:
    rng = np.random.default_rng(seed)
    start = time.perf_counter()
    for _ in range(batches):
        batch = store.sample(batch_size, rng)
        assert len(batch) == batch_size
    return time.perf_counter() - start


def _make_stores(root: Path, max_windows: int) -> dict:
    return {
        "replay-buffer (WAL, NORMAL)": BufferStore(root / "buffer.sqlite", max_windows=max_windows),
        "replay-buffer (WAL, FULL)": BufferStore(root / "buffer-full.sqlite", max_windows=max_windows,
                                                 synchronous="FULL"),
        "files+json": FilesJsonStore(root / "files", max_windows=max_windows),
        "sqlite-full (no WAL)": SqliteFullStore(root / "naive.sqlite", max_windows=max_windows),
    }


def bench_large(root: Path, args: argparse.Namespace) -> None:
    """Rounds interleave the stores and the best round counts, so load from other processes hits all alike."""
    size = int(args.window_mb * 1024 * 1024)
    rng = np.random.default_rng(0)
    payloads = [rng.bytes(size) for _ in range(8)]
    stores = _make_stores(root / "large", args.max_windows)
    per_round = max(args.windows // args.rounds, 1)
    print(f"\n{per_round * args.rounds} inserts of {size / 1e6:.2f} MB windows, bound {args.max_windows} windows; "
          f"{args.batches * args.rounds} sampled batches of {args.batch_size}; best of {args.rounds} rounds")
    inserts: dict[str, list[float]] = {name: [] for name in stores}
    samples: dict[str, list[float]] = {name: [] for name in stores}
    for round_index in range(args.rounds):
        for name, store in stores.items():
            inserts[name].append(per_round / _time_inserts(store, payloads, per_round))
        for name, store in stores.items():
            samples[name].append(args.batches / _time_samples(store, batches=args.batches,
                                                              batch_size=args.batch_size, seed=round_index))
    for name, store in stores.items():
        best_insert, best_sample = max(inserts[name]), max(samples[name])
        print(f"  {name:28s} insert {best_insert:8.1f} windows/s ({best_insert * size / 1e6:7.1f} MB/s)"
              f"   sample {best_sample:8.1f} batches/s ({best_sample * args.batch_size * size / 1e6:7.1f} MB/s)")
        if hasattr(store, "close"):
            store.close()
    ours = max(inserts["replay-buffer (WAL, NORMAL)"]), max(samples["replay-buffer (WAL, NORMAL)"])
    for name in ("files+json", "sqlite-full (no WAL)"):
        print(f"  ratio replay-buffer / {name:22s} insert x{ours[0] / max(inserts[name]):.2f}   "
              f"sample x{ours[1] / max(samples[name]):.2f}")


def bench_index(root: Path, args: argparse.Namespace) -> None:
    """Sampling with many stored windows: the buffer reads its small index; naive stores read every blob."""
    root = root / "index"
    root.mkdir()
    rng = np.random.default_rng(1)
    payloads = [rng.bytes(args.small_kb * 1024) for _ in range(16)]
    buffer = BufferStore(root / "buffer.sqlite", max_windows=args.index_rows)
    naive = SqliteFullStore(root / "naive.sqlite", max_windows=args.index_rows)
    _time_inserts(buffer, payloads, args.index_rows)
    naive.fill(payloads, args.index_rows)
    batches = args.batches * args.rounds
    ours = batches / _time_samples(buffer, batches=batches, batch_size=args.batch_size)
    theirs = batches / _time_samples(naive, batches=batches, batch_size=args.batch_size)
    print(f"\nsampling batches of {args.batch_size} from {args.index_rows} windows of {args.small_kb} KiB")
    print(f"  replay-buffer {ours:8.1f} batches/s   sqlite ORDER BY random() {theirs:8.1f} batches/s   "
          f"ratio x{ours / theirs:.2f}")
    buffer.close()
    naive.close()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--windows", type=int, default=180, help="inserts of large windows, over all rounds")
    parser.add_argument("--window-mb", type=float, default=1.0, help="size of a large window [MiB]")
    parser.add_argument("--max-windows", type=int, default=64, help="bound of every store (eviction runs)")
    parser.add_argument("--batches", type=int, default=40, help="sampled batches per store and round")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds; the best one is reported")
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--index-rows", type=int, default=10_000, help="windows in the sampling-scale part")
    parser.add_argument("--small-kb", type=int, default=4, help="size of a window in that part [KiB]")
    parser.add_argument("--dir", type=Path, default=None, help="scratch directory on the disk to measure")
    args = parser.parse_args()
    root = Path(tempfile.mkdtemp(prefix="bench-replay-", dir=args.dir))
    try:
        bench_large(root, args)
        bench_index(root, args)
    finally:
        shutil.rmtree(root)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
