"""Node settings as ROS parameters: declared from the dataclass, validated by it, unknown names refused."""

from __future__ import annotations

import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter

from selfsup_motion_ros.nodes.params import declare_settings
from selfsup_motion_ros.nodes.settings import TrainerSettings


def _node(context, name: str, **overrides) -> Node:
    return Node(name, context=context,
                parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()])


def test_overrides_become_settings_and_bad_values_are_refused(ros_context):
    node = _node(ros_context, "params_probe_ok", batch_size=4, use_sim_time=False)
    try:
        settings = declare_settings(node, TrainerSettings)
        assert settings.batch_size == 4 and node.get_parameter("batch_size").value == 4
    finally:
        node.destroy_node()
    node = _node(ros_context, "params_probe_inf", checkpoint_period_s=float("inf"))
    try:
        with pytest.raises(ValueError, match="checkpoint_period_s must be > 0, got inf"):
            declare_settings(node, TrainerSettings)
    finally:
        node.destroy_node()


@pytest.mark.parametrize("name", ["max_rate_hzz", "frobnicate"])
def test_an_unknown_parameter_is_an_error_naming_it_and_the_known_ones(ros_context, name):
    node = _node(ros_context, f"params_probe_{name}", **{name: 1})
    try:
        with pytest.raises(ValueError, match=rf"unknown parameter\(s\) \['{name}'\]; known: .*'batch_size'"):
            declare_settings(node, TrainerSettings)
        with pytest.raises(ValueError, match=r"unknown parameter\(s\) \['bogus'"):
            declare_settings(node, TrainerSettings, bogus=2)
    finally:
        node.destroy_node()


def test_a_node_that_cannot_start_says_why_in_one_line_and_exits_2(tmp_path):
    """A fresh process (never a fork): one stderr line and status 2; the traceback only at log level debug."""
    import subprocess
    import sys

    command = [sys.executable, "-m", "selfsup_motion_ros.nodes.predictor", "--ros-args",
               "-p", f"checkpoint:={tmp_path / 'missing'}"]
    plain = subprocess.run(command, capture_output=True, text=True, timeout=120)
    assert plain.returncode == 2, plain.stderr
    lines = [line for line in plain.stderr.splitlines() if line.strip()]
    assert lines == [f"PredictorNode: error: predictor: no checkpoint at {tmp_path / 'missing'}"]
    debug = subprocess.run([*command, "--log-level", "debug"], capture_output=True, text=True, timeout=120)
    assert debug.returncode != 0 and "Traceback" in debug.stderr


def test_cli_errors_are_one_line_unless_debug(tmp_path, capsys):
    from selfsup_motion_ros.cli import main

    missing = tmp_path / "missing"
    assert main(["play", str(missing)]) == 2
    assert capsys.readouterr().err.strip() == f"selfsup-motion play: error: no bag at {missing}"
    with pytest.raises(ValueError, match="no bag at"):
        main(["--debug", "play", str(missing)])
