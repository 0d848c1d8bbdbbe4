"""The launcher: launch YAML parsing and its errors, and real runs (separate processes and one process) that replay
a bag while a recorder writes what it hears into an MCAP bag."""

from __future__ import annotations

import pytest
import yaml
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from selfsup_motion_ros.data.bag import BagReader
from selfsup_motion_ros.launcher import launch, read_launch_file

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


def _launch_file(tmp_path, bag, *, single_process: bool):
    path = tmp_path / "launch.yaml"
    path.write_text(yaml.safe_dump({
        "launch": {"processes": ["player"], "linger_s": 1.0, "shutdown_timeout_s": 20.0,
                   "record_topics": ["/chatter:std_msgs/msg/String"], "single_process": single_process},
        # A generous discovery delay: a loaded CI machine can take over a second to match two processes.
        "player": {"ros__parameters": {"bag": str(bag), "rate": 2.0, "delay_s": 3.0}},
    }))
    return path


@pytest.mark.parametrize("single_process", [False, True], ids=["processes", "one-process"])
def test_replay_is_recorded(tmp_path, chatter_bag, single_process):
    out = tmp_path / "recorded"
    codes = launch(read_launch_file(_launch_file(tmp_path, chatter_bag, single_process=single_process)),
                   record=str(out))
    assert codes == {"recorder": 0, "player": 0}
    with BagReader(out) as reader:
        texts = [msg.data for _, _, msg in reader.raw_messages(["/chatter"])]
    # The recorder subscribed before the player started, so it heard every message, in order.
    assert texts == [f"m{i}" for i in range(20)]


def test_launch_file_errors(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump({"launch": {"processes": ["player", "planner"]}}))
    with pytest.raises(ValueError, match=r"unknown node\(s\) \['planner'\]"):
        read_launch_file(path)
    path.write_text(yaml.safe_dump({"launch": {"lingr_s": 1}}))
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['lingr_s'\]"):
        read_launch_file(path)
    path.write_text(yaml.safe_dump({"predictor": {"checkpoint": "x"}}))
    with pytest.raises(ValueError, match="exactly 'ros__parameters'"):
        read_launch_file(path)
    with pytest.raises(FileNotFoundError):
        read_launch_file(tmp_path / "missing.yaml")
    ok = read_launch_file(_launch_file(tmp_path, "b", single_process=False), overrides={"player": {"rate": 0.5}})
    assert ok.node_parameters["player"] == {"bag": "b", "rate": 0.5, "delay_s": 3.0}


def test_failure_policy_restarts_workers_with_backoff_then_shuts_down():
    from selfsup_motion_ros.launcher import LaunchConfig

    cfg = LaunchConfig(max_restarts=2, restart_backoff_s=1.5)
    assert cfg.failure_action("trainer", 0) == ("restart", 1.5)
    assert cfg.failure_action("trainer", 1) == ("restart", 3.0)
    assert cfg.failure_action("trainer", 2) == ("shutdown", 0.0)  # out of restarts
    assert cfg.failure_action("predictor", 0)[0] == "restart"
    assert cfg.failure_action("player", 0) == ("shutdown", 0.0)  # not restartable by default
    strict = LaunchConfig(on_failure={"trainer": "shutdown"})
    assert strict.failure_action("trainer", 0) == ("shutdown", 0.0)
    assert strict.failure_action("labeler", 0) == ("shutdown", 0.0)
    with pytest.raises(ValueError, match="on_failure"):
        LaunchConfig(on_failure={"trainer": "reboot"})
    with pytest.raises(ValueError, match="on_failure"):
        LaunchConfig(on_failure={"planner": "restart"})
