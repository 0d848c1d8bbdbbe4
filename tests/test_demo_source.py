"""The demo's old-rig windows, which online batches replay so that the rig the initial checkpoint learned on is not
forgotten: a training scene simulated with the scene mix and labelled once, then reused."""

from __future__ import annotations

import pytest

from selfsup_motion_ros.commands.demo import _source_windows
from selfsup_motion_ros.config import load_config
from selfsup_motion_ros.training.replay_buffer import ReplayBuffer


def test_source_windows_are_made_once_then_reused(tmp_path):
    config = load_config(overrides={"sim": {"resolution": [320, 180]}})
    path = tmp_path / "source-7" / "windows.sqlite"
    assert _source_windows(path, seed=7, duration_s=3.0, config=config) == path
    assert (tmp_path / "source-7" / "bag").is_dir()
    with ReplayBuffer(path, readonly=True) as buffer:
        assert len(buffer) > 0 and {m.scene for m in buffer.metadata_since(0)} == {"bag"}
    made = path.stat().st_mtime_ns
    assert _source_windows(path, seed=8, duration_s=3.0, config=config) == path
    assert path.stat().st_mtime_ns == made  # an existing file is the old rig's windows as they are
    with pytest.raises(FileNotFoundError, match=r"missing.*windows\.sqlite"):
        _source_windows(tmp_path / "elsewhere.sqlite", seed=7, duration_s=3.0, config=config)
