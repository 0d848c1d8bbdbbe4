"""``demo``'s replay options (and the bags it is given) are checked before anything is simulated or launched."""

from __future__ import annotations

import pytest

from selfsup_motion_ros.cli import main as cli


@pytest.mark.parametrize("argv, message", [
    (["--rate", "0"], "--rate must be > 0, got 0.0"),
    (["--rate", "-1"], "--rate must be > 0, got -1.0"),
    (["--passes", "0"], "--passes must be >= 1, got 0"),
    (["--config", "no/such/config.yaml"], "--config no/such/config.yaml is not a file"),
    (["--source-bag", "no/such/bag"], "--source-bag no/such/bag is not a bag directory"),
])
def test_bad_replay_options_are_refused_with_the_value(tmp_path, capsys, argv, message):
    assert cli(["demo", "--out", str(tmp_path / "run"), *argv]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "run").exists()
