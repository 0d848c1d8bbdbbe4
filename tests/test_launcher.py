"""The launcher: real runs of ROS 2 YAML launch files (separate processes and one process) that replay a bag while a
recorder writes what it hears, and two namespaced systems side by side on one graph."""

from __future__ import annotations

import pytest
import torch
import yaml
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from selfsup_motion_ros.adapters.diagnostics import diagnostic_array_to_health
from selfsup_motion_ros.config import load_config
from selfsup_motion_ros.core.config import to_dict
from selfsup_motion_ros.data.bag import BagReader
from selfsup_motion_ros.launch_description import LaunchNode, read_launch_file
from selfsup_motion_ros.launcher import failure_action, launch
from selfsup_motion_ros.model.builder import build_model
from selfsup_motion_ros.training.checkpoint import save_checkpoint

# Real rclpy graphs whose timing depends on the load of the (2-core) machine: a run that misses a deadline is
# retried, a real failure fails every try.
pytestmark = pytest.mark.flaky(reruns=2)

MS = 1_000_000


@pytest.fixture
def chatter_bag(tmp_path):
    store = get_typestore(Stores.ROS2_JAZZY)
    string = store.types["std_msgs/msg/String"]
    path = tmp_path / "chatter"
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection("/chatter", "std_msgs/msg/String", typestore=store)
        for i in range(20):
            writer.write(conn, 10**18 + i * 50 * MS, store.serialize_cdr(string(data=f"m{i}"), "std_msgs/msg/String"))
    return path


def _replay_launch_file(tmp_path, *, single_process: bool):
    """A player and a recorder of its /chatter; the recorder only with record:=true."""
    path = tmp_path / "replay.launch.yaml"
    path.write_text(yaml.safe_dump({"launch": [
        {"arg": {"name": "bag"}},
        {"arg": {"name": "out"}},
        {"arg": {"name": "linger_s", "default": "1.0"}},
        {"arg": {"name": "single_process", "default": str(single_process).lower()}},
        {"node": {"pkg": "selfsup_motion_ros", "exec": "recorder", "name": "recorder", "sigterm_timeout": 20.0,
                  "param": [{"name": "out", "value": "$(var out)"},
                            {"name": "topics", "value": ["chatter:std_msgs/msg/String"]}]}},
        # A generous discovery delay: a loaded CI machine can take over a second to match two processes.
        {"node": {"pkg": "selfsup_motion_ros", "exec": "bag_player", "name": "bag_player", "on_exit": "shutdown",
                  "param": [{"name": "bag", "value": "$(var bag)"}, {"name": "rate", "value": 2.0},
                            {"name": "delay_s", "value": 3.0}]}},
    ]}))
    return path


@pytest.mark.parametrize("single_process", [False, True], ids=["processes", "one-process"])
def test_replay_is_recorded(tmp_path, chatter_bag, single_process):
    out = tmp_path / "recorded"
    description = read_launch_file(_replay_launch_file(tmp_path, single_process=single_process),
                                   arguments={"bag": str(chatter_bag), "out": str(out)})
    assert launch(description) == {"recorder": 0, "bag_player": 0}
    with BagReader(out) as reader:
        texts = [msg.data for _, _, msg in reader.raw_messages(["/chatter"])]
    # The recorder subscribed before the player started, so it heard every message, in order.
    assert texts == [f"m{i}" for i in range(20)]


SMALL = {"grid": {"x_range": [-8.0, 8.0], "y_range": [-8.0, 8.0]}, "model": {"width_mult": 0.125}}


def test_two_namespaced_systems_run_side_by_side_on_one_graph(tmp_path, synthetic_bag):
    """The shipped launch structure twice, under /car1 and /car2 (each a player, a predictor and a recorder): each
    system hears only its own bag and publishes under its namespace; diagnostics name the namespace."""
    config_file = tmp_path / "small.yaml"
    config_file.write_text(yaml.safe_dump(SMALL))
    config = load_config(config_file)
    torch.manual_seed(0)
    checkpoints = tmp_path / "checkpoints"
    save_checkpoint(checkpoints, model_state=build_model(config.model, config.grid).state_dict(),
                    config=to_dict(config), step=0)
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump({
        "/**/predictor": {"ros__parameters": {"config_file": str(config_file), "checkpoint": str(checkpoints)}},
        "/**/bag_player": {"ros__parameters": {"bag": str(synthetic_bag), "rate": 0.5, "delay_s": 5.0,
                                               "topics": ["/lidar_top", "/tf", "/tf_static"]}},
        "/**/recorder": {"ros__parameters": {"topics": ["motion/bev_flow:selfsup_motion_msgs/msg/BevFlowGrid",
                                                        "/diagnostics:diagnostic_msgs/msg/DiagnosticArray"]}},
    }))

    def system(namespace: str) -> dict:
        return {"group": [
            {"push-ros-namespace": {"namespace": namespace}},
            *({"node": {"pkg": "selfsup_motion_ros", "exec": executable, "name": executable, "sigterm_timeout": 30.0,
                        **({"on_exit": "shutdown"} if executable == "bag_player" else {}),
                        "param": [{"from": str(params)}]
                        + ([{"name": "out", "value": str(tmp_path / namespace)}] if executable == "recorder" else [])}}
              for executable in ("recorder", "predictor", "bag_player")),
        ]}

    path = tmp_path / "two.launch.yaml"
    path.write_text(yaml.safe_dump({"launch": [{"arg": {"name": "linger_s", "default": "2.0"}},
                                               system("car1"), system("car2")]}))
    description = read_launch_file(path)
    assert sorted(n.key for n in description.nodes) == sorted(f"{ns}/{e}" for ns in ("car1", "car2")
                                                              for e in ("recorder", "predictor", "bag_player"))
    codes = launch(description)
    # Both players reaching their end stops the run; which one ends it first, the other is stopped (0 or SIGINT).
    assert all(c in (0, -2, 130) for c in codes.values()), codes
    for namespace, other in (("car1", "car2"), ("car2", "car1")):
        with BagReader(tmp_path / namespace) as reader:
            topics = set(reader.summary())
            flows = list(reader.raw_messages([f"/{namespace}/motion/bev_flow"]))
            statuses = {h.name for _, _, msg in reader.raw_messages(["/diagnostics"])
                        for h in diagnostic_array_to_health(msg)[1]}
        assert f"/{other}/motion/bev_flow" not in topics and "/motion/bev_flow" not in topics, topics
        assert flows, f"{namespace}: no BEV motion published under /{namespace}"
        assert f"{namespace}/selfsup_motion/predictor" in statuses, statuses


def test_failure_policy_respawns_then_shuts_down():
    worker = LaunchNode(executable="trainer", name="trainer", respawn=True, respawn_delay_s=1.5, respawn_max_retries=2)
    assert failure_action(worker, 0) == ("restart", 1.5)
    assert failure_action(worker, 1) == ("restart", 1.5)
    assert failure_action(worker, 2) == ("shutdown", 0.0)  # out of retries
    forever = LaunchNode(executable="trainer", name="trainer", respawn=True)  # respawn_max_retries -1: no limit
    assert failure_action(forever, 100) == ("restart", 0.0)
    assert failure_action(LaunchNode(executable="bag_player", name="bag_player"), 0) == ("shutdown", 0.0)
