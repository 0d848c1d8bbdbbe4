"""The labels config section: the shipped YAML holds the defaults; bad values name the key."""

from __future__ import annotations

from pathlib import Path

import pytest

from selfsup_motion_ros.config import load_config
from selfsup_motion_ros.labels.config import LabelsConfig, MaskConfig, WindowConfig

ROOT = Path(__file__).resolve().parents[1]


def test_shipped_yaml_is_the_defaults():
    assert load_config(ROOT / "config" / "labels.yaml").labels == LabelsConfig()


def test_bad_values_are_named():
    with pytest.raises(ValueError, match="frame_offsets must start with 0.0"):
        WindowConfig(frame_offsets=(0.5, 0.0))
    with pytest.raises(ValueError, match="tau_2d must be > 0"):
        MaskConfig(tau_2d=0.0)
    with pytest.raises(ValueError, match="unknown key"):
        load_config(overrides={"labels": {"mask": {"tau2d": 3.0}}})
    with pytest.raises(ValueError, match="unseen"):
        load_config(overrides={"labels": {"mask": {"unseen": "maybe"}}})


def test_window_horizon_and_lookback():
    window = WindowConfig()
    assert window.horizon == 1.0 and window.lookback == -1.0
