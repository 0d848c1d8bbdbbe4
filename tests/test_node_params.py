"""Node settings as ROS parameters: declared from the dataclass, validated by it, unknown names refused."""

from __future__ import annotations

import contextlib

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


@contextlib.contextmanager
def _parameter_service(context, name: str, **declare):
    """A node with TrainerSettings declared (``declare``: declare_settings' keywords) and a parameter client of it
    over DDS, spun by one executor; yields (node, settings, client, call), ``call(future)`` -> its result."""
    import time

    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter_client import AsyncParameterClient

    node = _node(context, name)
    probe = Node(f"{name}_client", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    executor.add_node(probe)

    def call(future):
        executor.spin_until_future_complete(future, timeout_sec=20.0)
        return future.result()

    try:
        settings = declare_settings(node, TrainerSettings, **declare)
        client = AsyncParameterClient(probe, name)
        deadline = time.monotonic() + 20.0
        while not client.services_are_ready() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        assert client.services_are_ready()
        yield node, settings, client, call
    finally:
        executor.shutdown()
        probe.destroy_node()
        node.destroy_node()


def test_settings_cannot_be_changed_at_run_time_and_say_so_over_the_parameter_service(ros_context):
    """A remote ``ros2 param set`` (the parameter service over DDS) on a running node is refused with a reason."""
    with _parameter_service(ros_context, "params_probe_runtime") as (node, settings, client, call):
        results = call(client.set_parameters([Parameter("batch_size", value=-3),
                                              Parameter("min_windows", value=-1)])).results
        assert [r.successful for r in results] == [False, False]
        assert all("read-only" in r.reason for r in results), [r.reason for r in results]
        assert node.get_parameter("batch_size").value == settings.batch_size  # unchanged
        descriptor = call(client.describe_parameters(["batch_size"])).descriptors[0]
        assert descriptor.read_only and "TrainerSettings.batch_size" in descriptor.description


def test_live_settings_are_validated_by_the_dataclass_over_the_parameter_service(ros_context):
    """``ros2 param set`` of a live setting: a valid value reaches the node, a bad one is refused with the reason
    (the descriptor's range, or the dataclass's own rule at a strict bound); read-only ones stay refused."""
    seen = []
    with _parameter_service(ros_context, "params_probe_live", on_change=seen.append) as (node, _, client, call):
        def set_one(name, value):
            return call(client.set_parameters([Parameter(name, value=value)])).results[0]

        assert set_one("max_steps_per_s", 2.5).successful
        assert seen[-1].max_steps_per_s == 2.5 and seen[-1].batch_size == 2
        below = set_one("max_steps_per_s", -1.0)
        assert not below.successful and "out of range" in below.reason, below.reason
        strict = set_one("checkpoint_period_s", 0.0)  # inside the closed range, refused by the rule "> 0"
        assert not strict.successful and strict.reason == "trainer: checkpoint_period_s must be > 0, got 0.0"
        assert not set_one("batch_size", 8).successful  # read at start
        assert len(seen) == 1 and node.get_parameter("max_steps_per_s").value == 2.5

        described = call(client.describe_parameters(["min_windows", "checkpoint_period_s", "batch_size"]))
        windows, period, batch = described.descriptors
        assert not windows.read_only and windows.integer_range[0].from_value == 1
        assert period.floating_point_range[0].from_value == 0.0 and period.additional_constraints == "> 0"
        assert batch.read_only and batch.integer_range[0].from_value == 1


def test_an_out_of_range_value_at_start_is_an_error_naming_the_range(ros_context):
    node = _node(ros_context, "params_probe_range", num_threads=-3)
    try:
        with pytest.raises(ValueError, match=r"^params_probe_range: num_threads must be >= 1, got -3$"):
            declare_settings(node, TrainerSettings)
    finally:
        node.destroy_node()
    from selfsup_motion_ros.nodes.settings import PredictorSettings

    node = _node(ros_context, "params_probe_choice", checkpoint="x", precision="bogus")
    try:
        with pytest.raises(ValueError, match=r"precision must be one of \('fp32', 'bf16', 'int8'\), got 'bogus'"):
            declare_settings(node, PredictorSettings)
    finally:
        node.destroy_node()


def test_every_parameter_is_described_and_the_parameter_page_is_current():
    import dataclasses
    from pathlib import Path

    from selfsup_motion_ros.nodes.params import field_descriptions, parameters_page
    from selfsup_motion_ros.nodes.settings import LabelerSettings, PredictorSettings

    for cls in (PredictorSettings, LabelerSettings, TrainerSettings):
        described = field_descriptions(cls)
        missing = [f.name for f in dataclasses.fields(cls) if not described.get(f.name)]
        assert missing == [], f"{cls.__name__} fields without a description: {missing}"
    assert field_descriptions(TrainerSettings)["min_windows"] == "wait until the buffer holds this many windows."
    assert field_descriptions(LabelerSettings)["stall_s"].endswith("0 = no watchdog).")  # continuation joined
    page = Path(__file__).resolve().parents[1] / "docs" / "parameters.md"
    assert page.read_text() == parameters_page(), \
        "docs/parameters.md is stale: python -m selfsup_motion_ros.nodes.params > docs/parameters.md"


def test_empty_list_settings_are_string_arrays_that_take_overrides(ros_context):
    from selfsup_motion_ros.nodes.settings import PlayerSettings

    node = _node(ros_context, "params_probe_player_default", bag="some/bag")
    try:
        assert declare_settings(node, PlayerSettings).topics == ()
        from rcl_interfaces.msg import ParameterType
        assert node.describe_parameter("topics").type == ParameterType.PARAMETER_STRING_ARRAY  # not a byte array
    finally:
        node.destroy_node()
    node = _node(ros_context, "params_probe_player_topics", bag="some/bag", topics=["/lidar_top", "/tf"])
    try:
        assert declare_settings(node, PlayerSettings).topics == ("/lidar_top", "/tf")
    finally:
        node.destroy_node()


def test_the_workspace_has_ros2_run_executables_for_every_node(tmp_path):
    """`ros2 run selfsup_motion_ros <node>` finds lib/selfsup_motion_ros/<node> of the colcon build (scripts/setup.sh)."""
    import subprocess
    from pathlib import Path

    install = Path(__file__).resolve().parents[1] / "ros_ws" / "install" / "selfsup_motion_ros"
    lib = install / "lib" / "selfsup_motion_ros"
    for node in ("predictor", "labeler", "trainer", "recorder", "bag_player"):
        assert (lib / node).is_file() and (lib / node).stat().st_mode & 0o111, node
    run = subprocess.run([str(lib / "predictor"), "--ros-args", "-p", f"checkpoint:={tmp_path / 'missing'}"],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 2, run.stderr
    assert [line for line in run.stderr.splitlines() if line.strip()] == [
        f"PredictorNode: error: predictor: no checkpoint at {tmp_path / 'missing'}"]


def test_each_node_publishes_and_subscribes_what_its_table_says_and_help_prints_it(ros_context, tmp_path):
    """The topic tables (docs/parameters.md, ``--help``) against the nodes' own publishers and subscriptions, in a
    namespace: relative names land under it, /diagnostics stays absolute."""
    import subprocess
    import sys

    import torch
    import yaml

    from selfsup_motion_ros.config import load_config
    from selfsup_motion_ros.core.config import to_dict
    from selfsup_motion_ros.model.builder import build_model
    from selfsup_motion_ros.nodes.labeler import LabelerNode
    from selfsup_motion_ros.nodes.params import settings_of
    from selfsup_motion_ros.nodes.predictor import PredictorNode
    from selfsup_motion_ros.nodes.trainer import TrainerNode
    from selfsup_motion_ros.training.checkpoint import save_checkpoint

    small = {"grid": {"x_range": [-8.0, 8.0], "y_range": [-8.0, 8.0]}, "model": {"width_mult": 0.125}}
    config_file = tmp_path / "small.yaml"
    config_file.write_text(yaml.safe_dump(small))
    config = load_config(config_file)
    torch.manual_seed(0)
    save_checkpoint(tmp_path / "ckpt", model_state=build_model(config.model, config.grid).state_dict(),
                    config=to_dict(config), step=0)
    ros_own = {"/rosout", "/parameter_events"}

    def expected(name: str) -> set[str]:
        cls = settings_of(name)
        names = set()
        for t in cls.TOPICS:
            for camera in ([c.name for c in config.topics.cameras] if "CAMERA" in t.name else [None]):
                topic = t.name.replace("CAMERA", camera) if camera else t.name
                names.add((t.direction, topic if topic.startswith("/") else f"/car1/{topic}"))
        return names

    def actual(node) -> set[str]:
        return ({("in", s.topic_name) for s in node.subscriptions}
                | {("out", p.topic_name) for p in node.publishers if p.topic_name not in ros_own})

    common = {"context": ros_context, "namespace": "/car1"}
    nodes = {"predictor": PredictorNode(config_file=str(config_file), checkpoint=str(tmp_path / "ckpt"), **common),
             "labeler": LabelerNode(config_file=str(config_file), buffer_path=str(tmp_path / "r.sqlite"), **common),
             "trainer": TrainerNode(config_file=str(config_file), buffer_path=str(tmp_path / "r.sqlite"),
                                    checkpoint_dir=str(tmp_path / "t"), from_scratch=True, **common)}
    try:
        for name, node in nodes.items():
            assert actual(node) == expected(name), name
    finally:
        for node in nodes.values():
            node.destroy_node()
    shown = subprocess.run([sys.executable, "-m", "selfsup_motion_ros.nodes.predictor", "--help"],
                           capture_output=True, text=True, timeout=120)
    assert shown.returncode == 0 and "`motion/bev_flow`" in shown.stdout and "`max_rate_hz`" in shown.stdout, \
        shown.stderr
