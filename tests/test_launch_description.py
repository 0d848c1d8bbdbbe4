"""The ROS 2 YAML launch format as the launcher reads it: arguments, substitutions, namespaces, params files with
wildcards, conditions, and the errors for what it does not take."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from selfsup_motion_ros.launch_description import params_file_section, read_launch_file

REPO = Path(__file__).resolve().parents[1]


def _write(tmp_path, entities, name="t.launch.yaml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump({"launch": entities}))
    return path


def _node(executable: str, **attrs) -> dict:
    return {"node": {"pkg": "selfsup_motion_ros", "exec": executable, **attrs}}


def test_the_shipped_launch_file_in_the_root_and_in_a_namespace():
    plain = read_launch_file(REPO / "launch" / "online.launch.yaml")
    assert [n.key for n in plain.nodes] == ["labeler", "trainer", "predictor", "bag_player"]  # record:=false
    player, trainer = plain.node("bag_player"), plain.node("trainer")
    assert player.shutdown_on_exit and not player.respawn and player.parameters["bag"] == "bags/generated/heldout-101"
    assert trainer.prefix == ("nice", "-n", "15") and trainer.respawn and trainer.respawn_max_retries == 3
    assert trainer.parameters["use_sim_time"] is False and trainer.parameters["max_steps_per_s"] == 1.0
    assert plain.supervision.linger_s == 4.0
    car = read_launch_file(REPO / "launch" / "online.launch.yaml",
                           arguments={"namespace": "car1", "record": "true", "record_out": "out", "bag": "b"})
    assert [n.fully_qualified_name for n in car.nodes] == ["/car1/recorder", "/car1/labeler", "/car1/trainer",
                                                           "/car1/predictor", "/car1/bag_player"]
    assert car.node("car1/recorder").parameters["out"] == "out" and car.node("car1/bag_player").parameters["bag"] == "b"
    assert car.node("car1/predictor").ros_arguments() == ["-r", "__node:=predictor", "-r", "__ns:=/car1",
                                                          "-r", "/clock:=clock"]
    # Two vehicles keep their own files: run_dir places every node's buffer and checkpoints.
    other = read_launch_file(REPO / "launch" / "online.launch.yaml", arguments={"namespace": "car2", "run_dir": "r2"})
    assert other.node("car2/trainer").parameters["checkpoint_dir"] == "r2/checkpoints"
    assert other.node("car2/labeler").parameters["buffer_path"] == other.node("car2/trainer").parameters["buffer_path"]
    assert other.node("car2/predictor").parameters["checkpoint"] == "r2/checkpoints/serving"


def test_arguments_substitutions_conditions_and_types(tmp_path, monkeypatch):
    monkeypatch.setenv("SSM_TEST_RATE", "0.25")
    path = _write(tmp_path, [
        {"arg": {"name": "ns", "default": "a"}},
        {"arg": {"name": "with_recorder", "default": "false"}},
        {"arg": {"name": "stride"}},
        {"push-ros-namespace": {"namespace": "$(var ns)"}},
        _node("bag_player", param=[{"name": "bag", "value": "bags/$(var ns)"},
                                   {"name": "rate", "value": "$(env SSM_TEST_RATE)"},
                                   {"name": "loop", "value": "$(env SSM_TEST_UNSET false)"}],
              remap=[{"from": "/tf", "to": "tf"}]),
        _node("recorder", **{"if": "$(var with_recorder)"}),
        _node("predictor", namespace="/other", param=[{"name": "arrow_stride", "value": "$(var stride)"}]),
        {"group": [{"push-ros-namespace": {"namespace": "inner"}}, _node("trainer")]},
        _node("labeler", **{"unless": "$(var with_recorder)"}),
    ])
    d = read_launch_file(path, arguments={"stride": "8"})
    assert [n.fully_qualified_name for n in d.nodes] == ["/a/bag_player", "/other/predictor", "/a/inner/trainer",
                                                         "/a/labeler"]
    player = d.node("a/bag_player")
    assert player.parameters == {"bag": "bags/a", "rate": 0.25, "loop": False}  # read as YAML, as launch_ros does
    assert player.remaps == (("/tf", "tf"),)
    assert d.node("other/predictor").parameters == {"arrow_stride": 8}
    assert [n.key for n in read_launch_file(path, arguments={"stride": "1", "with_recorder": "true"}).nodes][:2] == \
        ["a/bag_player", "a/recorder"]


def test_params_file_sections_match_node_names_with_wildcards(tmp_path):
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump({
        "/**": {"ros__parameters": {"everyone": 1}},
        "/**/predictor": {"ros__parameters": {"any_ns": 2}},
        "predictor": {"ros__parameters": {"root_only": 3}},
        "car1": {"predictor": {"ros__parameters": {"nested": 4}}},
        "/car*/pred*": {"ros__parameters": {"star": 5}},
        "/car1/labeler": {"ros__parameters": {"other_node": 6}},
    }))
    assert params_file_section(path, "/predictor") == {"everyone": 1, "any_ns": 2, "root_only": 3}
    assert params_file_section(path, "/car1/predictor") == {"everyone": 1, "any_ns": 2, "nested": 4, "star": 5}
    assert params_file_section(path, "/car1/sub/predictor") == {"everyone": 1, "any_ns": 2}
    with pytest.raises(FileNotFoundError, match="parameter file not found"):
        params_file_section(tmp_path / "missing.yaml", "/predictor")


@pytest.mark.parametrize("entities, arguments, message", [
    ([_node("predictor", nmae="x")], {}, r"node: unknown attribute\(s\) \['nmae'\]"),
    ([{"include": {"file": "x"}}], {}, r"entity 'include' is not supported"),
    ([{"node": {"pkg": "demo_nodes_cpp", "exec": "talker"}}], {}, r"starts the selfsup_motion_ros executables"),
    ([{"arg": {"name": "bag"}}], {}, r"launch argument 'bag' has no default"),
    ([{"arg": {"name": "bag", "default": "b"}}], {"bga": "x"}, r"unknown launch argument\(s\) \['bga'\]"),
    ([_node("bag_player", param=[{"name": "bag", "value": "$(var nope)"}])], {}, r"no launch argument 'nope'"),
    ([_node("bag_player", param=[{"name": "bag", "value": "$(command ls)"}])], {}, r"'\$\(command ls\)' is not"),
    ([_node("bag_player", on_exit="restart")], {}, r"on_exit must be 'shutdown'"),
    ([_node("bag_player", respawn="sometimes")], {}, r"respawn: expected true or false"),
])
def test_what_is_not_understood_is_an_error_naming_it(tmp_path, entities, arguments, message):
    with pytest.raises(ValueError, match=message):
        read_launch_file(_write(tmp_path, entities), arguments=arguments)


def test_not_a_launch_file(tmp_path):
    with pytest.raises(FileNotFoundError):
        read_launch_file(tmp_path / "missing.launch.yaml")
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump({"predictor": {"ros__parameters": {"checkpoint": "x"}}}))
    with pytest.raises(ValueError, match="one root, 'launch:'"):
        read_launch_file(path)


def test_command_line_launch_arguments():
    import argparse

    from selfsup_motion_ros.commands.launch import add_arguments, launch_arguments

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = parser.parse_args(["f.launch.yaml", "--arg", "namespace:=car1", "--bag", "b", "--record", "out"])
    assert launch_arguments(args) == {"namespace": "car1", "bag": "b", "record": "true", "record_out": "out"}
    with pytest.raises(ValueError, match="--arg takes NAME:=VALUE, got 'namespace=car1'"):
        launch_arguments(parser.parse_args(["f.launch.yaml", "--arg", "namespace=car1"]))


def test_namespace_pushes_follow_launch_ros(tmp_path):
    """An absolute push replaces the namespace; an unscoped group's push goes on after the group."""
    path = _write(tmp_path, [
        {"push-ros-namespace": {"namespace": "a"}},
        {"group": [{"push-ros-namespace": {"namespace": "/b"}}, _node("predictor")]},
        _node("labeler"),
        {"group": {"scoped": "false", "children": [{"push-ros-namespace": {"namespace": "c"}}]}},
        _node("trainer"),
    ])
    assert [n.fully_qualified_name for n in read_launch_file(path).nodes] == ["/b/predictor", "/a/labeler",
                                                                            "/a/c/trainer"]


def test_malformed_yaml_is_a_value_error_naming_the_file(tmp_path):
    path = tmp_path / "broken.launch.yaml"
    path.write_text("launch:\n- node: {pkg: [unclosed\n")
    with pytest.raises(ValueError, match=r"broken.launch.yaml: not valid YAML"):
        read_launch_file(path)
