"""Typed config: YAML sections fill dataclasses; unknown keys and wrong types are errors naming the key."""

from __future__ import annotations

from pathlib import Path

import pytest

from selfsup_motion_ros.config import Config, load_config
from selfsup_motion_ros.core.config import to_dict

REPO = Path(__file__).resolve().parents[1]


def test_defaults_follow_the_topic_contract():
    """Relative names (the nodes resolve them in their namespace), absolute as a bag records them."""
    config = load_config()
    assert config.topics.lidar == "lidar_top" and config.topics.in_root().lidar == "/lidar_top"
    assert [c.name for c in config.topics.cameras][:2] == ["cam_front", "cam_front_left"]
    assert config.topics.in_root().cameras[0].image_topic == "/cam_front/image_rect_compressed"
    assert load_config(overrides={"topics": {"lidar": "/points"}}).topics.in_root().lidar == "/points"
    assert config.grid.shape == (256, 256)
    with pytest.raises(ValueError, match=r"not a ROS topic name .*'lidar': '~/points'"):
        load_config(overrides={"topics": {"lidar": "~/points"}})


def test_every_shipped_yaml_loads():
    """Config files load as Config; the launch files parse, and the config files their nodes name load too."""
    from selfsup_motion_ros.launch_description import read_launch_file

    files = sorted((REPO / "config").glob("*.yaml"))
    assert files, "config/ has no YAML files"
    for path in files:
        if path.name.endswith("_params.yaml"):  # a ROS params file, read through the launch file
            continue
        assert isinstance(load_config(path), Config), path
    launch_files = sorted((REPO / "launch").glob("*.launch.yaml"))
    assert launch_files, "launch/ has no launch files"
    for path in launch_files:
        for node in read_launch_file(path, arguments={"record": "true"}).nodes:
            if node.parameters.get("config_file"):
                assert isinstance(load_config(REPO / node.parameters["config_file"]), Config), (path, node.key)


def test_shipped_checkpoint_carries_the_config_it_is_made_with():
    """models/cpu-small's grid and model sections are config/cpu_small.yaml's, so a setting that acts at inference
    (such as ``model.state_threshold``) changed in one is changed in the other (scripts/make_init_checkpoint.sh)."""
    from selfsup_motion_ros.training.checkpoint import load_checkpoint

    shipped = load_checkpoint(REPO / "models" / "cpu-small").config
    shipped = load_config(overrides={"grid": shipped["grid"], "model": shipped["model"]})
    config = load_config(REPO / "config" / "cpu_small.yaml")
    assert (shipped.grid, shipped.model) == (config.grid, config.model)


def test_yaml_overrides_and_round_trip(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("grid:\n  cell_size: 0.5\n  x_range: [-16, 16]\n  y_range: [-16, 16]\n"
                    "topics:\n  lidar: /velodyne_points\n"
                    "  cameras:\n    - {name: front, image_topic: /front/image_raw, info_topic: /front/info,"
                    " image_transport: raw}\n")
    config = load_config(path)
    assert config.grid.shape == (64, 64)
    assert config.topics.lidar == "/velodyne_points"
    assert config.topics.cameras[0].image_transport == "raw"
    assert load_config(overrides=to_dict(config)) == config


@pytest.mark.parametrize("text, match", [
    ("grid:\n  cel_size: 0.5\n", r"grid: unknown key\(s\) \['cel_size'\]"),
    ("grid:\n  cell_size: fast\n", "grid.cell_size: expected a number"),
    ("nonsense: 1\n", "unknown key"),
    ("topics:\n  cameras:\n    - {name: f, image_topic: /a, info_topic: /b, image_transport: h264}\n",
     "image_transport"),
])
def test_bad_config_is_rejected_with_the_key(tmp_path, text, match):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ValueError, match=match):
        load_config(path)


def test_missing_file_is_reported(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.yaml"):
        load_config(tmp_path / "nope.yaml")


def test_presets_lay_over_the_config_in_order(tmp_path):
    """A preset is a partial config: mappings merge key by key, lists (cameras) are replaced; later presets win."""
    base = load_config(REPO / "config" / "cpu_small.yaml")
    rig = load_config(REPO / "config" / "cpu_small.yaml", presets=["rig-b"])
    assert rig.grid == base.grid and rig.model == base.model and rig.train == base.train  # only rig facts change
    assert (rig.sim.lidar.beams, rig.sim.lidar.rate_hz, rig.sim.lidar.frame_id) == (64, 10.0, "velodyne")
    assert rig.sim.lidar.min_range == base.sim.lidar.min_range  # keys the preset does not name stay
    assert [c.name for c in rig.sim.cameras] == [c.name for c in rig.topics.cameras] == \
        ["camera_front", "camera_left", "camera_right"]
    assert rig.topics.lidar == "points" and rig.topics.tf == base.topics.tf
    later = tmp_path / "ten-hz-cameras.yaml"
    later.write_text("sim:\n  camera_rate_hz: 5.0\n")
    both = load_config(None, presets=["rig-b", later])
    assert both.sim.camera_rate_hz == 5.0 and both.sim.lidar.beams == 64
    with pytest.raises(FileNotFoundError, match="known: .*rig-b"):
        load_config(None, presets=["no-such-rig"])
    with pytest.raises(FileNotFoundError, match="preset file not found"):
        load_config(None, presets=[tmp_path / "missing.yaml"])


def test_every_shipped_preset_loads_and_names_its_cameras_consistently():
    for path in sorted((REPO / "config" / "presets").glob("*.yaml")):
        config = load_config(None, presets=[path])
        assert [c.name for c in config.sim.cameras] == [c.name for c in config.topics.cameras], path
