"""The shared bound validator: the message names the section, the field, the rule and the bad value."""

from __future__ import annotations

import pytest

from selfsup_motion_ros.core.checks import require
from selfsup_motion_ros.nodes.settings import TrainerSettings
from selfsup_motion_ros.training.config import TrainConfig


def test_values_within_the_rule_pass():
    require("train.", "> 0", lr=1e-3, gamma=0.5)
    require("train.", ">= 0", weight_decay=0.0)
    require("train.", ">= 1", epochs=1)


@pytest.mark.parametrize(("rule", "value"), [("> 0", 0.0), ("> 0", -1), (">= 0", -0.5), (">= 1", 0)])
def test_first_bad_value_is_named(rule, value):
    with pytest.raises(ValueError, match=f"^sec.bad must be {rule}, got {value!r}$"):
        require("sec.", rule, good=5, bad=value)


def test_nan_breaks_every_rule():
    with pytest.raises(ValueError, match="x must be >= 0, got nan"):
        require("", ">= 0", x=float("nan"))


def test_unknown_rule_is_refused():
    with pytest.raises(ValueError, match="rule must be"):
        require("", "< 3", x=1)


def test_config_sections_use_it():
    with pytest.raises(ValueError, match="^train.background_weight must be >= 0, got -1.0$"):
        TrainConfig(background_weight=-1.0)
    with pytest.raises(ValueError, match="^trainer: min_windows must be >= 1, got 0$"):
        TrainerSettings(min_windows=0)


@pytest.mark.parametrize("value", [float("inf"), float("-inf")])
def test_infinity_breaks_every_rule(value):
    # inf > 0 holds in Python; a bound check that let it through would fail far from the setting.
    with pytest.raises(ValueError, match="x must be > 0, got"):
        require("", "> 0", x=value)


def test_setting_bounds_give_the_rule_and_check_the_settings():
    from dataclasses import dataclass

    from selfsup_motion_ros.core.checks import Bounds, check_settings, setting

    assert Bounds(at_least=1).rule() == ">= 1" and Bounds(above=0, at_most=1.5).rule() == "> 0 and <= 1.5"
    assert Bounds(choices=("a", "b")).rule() == "one of ('a', 'b')"
    assert Bounds(above=0).admits(0.1) and not Bounds(above=0).admits(0.0)
    assert not Bounds(at_least=0).admits(float("inf")) and not Bounds(at_least=0).admits(True)

    @dataclass(frozen=True)
    class Probe:
        rate: float = setting(1.0, above=0, live=True)
        mode: str = setting("a", choices=("a", "b"))

        def __post_init__(self) -> None:
            check_settings(self, "probe: ")

    assert Probe(rate=2.0, mode="b").rate == 2.0
    with pytest.raises(ValueError, match=r"^probe: rate must be > 0, got 0.0$"):
        Probe(rate=0.0)
    with pytest.raises(ValueError, match=r"^probe: mode must be one of \('a', 'b'\), got 'c'$"):
        Probe(mode="c")
