"""The cluster registrations of a prepared data set, kept on disk beside it: a run computes each window's once (in
its first epoch, ``Trainer.registration_cache``) and every later run on the set, a resumed one too, starts with
them, so its first epoch is as fast as its later ones (``bench/bench_train.py``: a first epoch that registers runs
at x2.4-2.7 of the original path, a later one at x3.9-4.4).

Layout: ``<data>/registrations/<settings digest>/<shard name>.npz``, one file per shard, holding ``identity`` (the
shard's size and modification time when it was registered: a shard made anew makes its file stale) and one (N, 2)
float16 array ``<labels>_<index>`` per registered window. The digest covers every setting a registration depends
on (the loss frames and their interval, ``loss.registration``, ``loss.target_margin``, the grid), so runs with
other settings keep their own files. Files are written whole (a temporary file of the writing process, renamed):
a run killed while writing leaves the previous file, and an unreadable one is passed over with a warning.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import zipfile
from collections.abc import MutableMapping, Sequence
from pathlib import Path

import numpy as np

from selfsup_motion_ros.config import Config
from selfsup_motion_ros.core.config import to_dict
from selfsup_motion_ros.training.samples import SampleShard

FORMAT = 1
STORE_DIR = "registrations"

Cache = MutableMapping[tuple[str, str], np.ndarray]


def settings_digest(config: Config) -> str:
    """16 hex digits naming the settings a window's registration depends on."""
    loss = config.loss
    settings = {"format": FORMAT, "frames": list(loss.frames), "frame_interval_s": loss.frame_interval_s,
                "registration": dataclasses.asdict(loss.registration), "target_margin": loss.target_margin,
                "grid": to_dict(config.grid)}
    return hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:16]


def _identity(path: Path) -> np.ndarray:
    stat = path.stat()
    return np.array([stat.st_size, stat.st_mtime_ns], dtype=np.int64)


class RegistrationStore:
    """The stored registrations of ``shards`` under ``config``'s settings.

    Cache keys are the trainer's: (sample key ``<shard path>:<index>``, label source)."""

    def __init__(self, shards: Sequence[SampleShard], config: Config) -> None:
        self.digest = settings_digest(config)
        self._shards = {str(shard.path): shard.path for shard in shards}
        self._stored: set[tuple[str, str]] = set()

    def file_of(self, shard: Path) -> Path:
        return shard.parent.parent / STORE_DIR / self.digest / shard.name

    def load_into(self, cache: Cache) -> int:
        """Add every stored registration of a shard still as it was registered to ``cache``; returns how many."""
        count = 0
        for name, shard in self._shards.items():
            file = self.file_of(shard)
            if not file.is_file():
                continue
            try:
                with np.load(file, allow_pickle=False) as stored:
                    if not np.array_equal(stored["identity"], _identity(shard)):
                        continue
                    entries = {entry: stored[entry] for entry in stored.files if entry != "identity"}
            except (OSError, ValueError, KeyError, zipfile.BadZipFile) as err:
                print(f"warning: {file} unreadable ({err}); its windows are registered again")
                continue
            for entry, steps in entries.items():
                source, index = entry.rsplit("_", 1)
                cache[(f"{name}:{index}", source)] = steps
                self._stored.add((f"{name}:{index}", source))
                count += 1
        return count

    def save(self, cache: Cache) -> int:
        """Write the file of every shard that ``cache`` holds registrations of beyond what is stored; returns how
        many files were written. An unwritable data set is reported, not raised: the run's result stands."""
        per_shard: dict[str, dict[tuple[str, str], np.ndarray]] = {}
        for (key, source), steps in cache.items():
            name = key.rpartition(":")[0]
            if name in self._shards:
                per_shard.setdefault(name, {})[(key, source)] = steps
        fresh = {name for name, entries in per_shard.items() if not entries.keys() <= self._stored}
        written = 0
        for name in sorted(fresh):
            shard = self._shards[name]
            file = self.file_of(shard)
            tmp = file.with_name(f".{file.name}.{os.getpid()}.tmp")  # runs side by side on one set each write their own
            try:
                file.parent.mkdir(parents=True, exist_ok=True)
                arrays = {f"{source}_{key.rpartition(':')[2]}": np.asarray(steps, np.float16)
                          for (key, source), steps in per_shard[name].items()}
                with open(tmp, "wb") as f:
                    np.savez(f, identity=_identity(shard), **arrays)
                os.replace(tmp, file)
            except OSError as err:
                print(f"warning: registrations of {shard} not stored ({err})")
                continue
            written += 1
            self._stored.update(per_shard[name])
        return written
