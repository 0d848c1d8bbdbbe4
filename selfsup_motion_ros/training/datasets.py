"""Where training samples come from: labelled windows in replay-buffer files (offline ``label`` output or the
online buffer), or ground-truth samples of bags (supervised baseline)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from selfsup_motion_ros.labels.window import LabelledWindow
from selfsup_motion_ros.training.replay_buffer import ReplayBuffer


class WindowDataset:
    """Every window of one or more replay-buffer files, loaded on demand by index."""

    def __init__(self, paths: Sequence[str | Path]) -> None:
        if not paths:
            raise ValueError("no window files given")
        self._buffers = []
        self._index: list[tuple[int, int]] = []  # (buffer, seq)
        for path in paths:
            if not Path(path).is_file():
                raise FileNotFoundError(f"window file not found: {path}")
            buffer = ReplayBuffer(path, readonly=True)
            self._buffers.append(buffer)
            self._index += [(len(self._buffers) - 1, meta.seq) for meta in buffer.metadata_since(0)]

    def __len__(self) -> int:
        return len(self._index)

    def load(self, indices: np.ndarray) -> list[LabelledWindow]:
        return [LabelledWindow.from_bytes(self._buffers[b].get(seq).payload)
                for b, seq in (self._index[i] for i in indices)]

    def close(self) -> None:
        for buffer in self._buffers:
            buffer.close()
