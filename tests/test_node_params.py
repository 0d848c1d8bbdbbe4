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
