"""Ground-truth samples of a bag for the evaluation: what is passed over is counted."""

from __future__ import annotations

from collections import Counter

from selfsup_motion_ros.config import load_config
from selfsup_motion_ros.data.gt_samples import gt_samples


def test_ground_truth_samples_count_the_sweeps_they_pass_over(synthetic_bag):
    skipped: Counter[str] = Counter()
    config = load_config(overrides={"grid": {"x_range": [-16.0, 16.0], "y_range": [-16.0, 16.0], "cell_size": 0.5}})
    samples = list(gt_samples(str(synthetic_bag), config, progress=False, skipped=skipped))
    # A 3 s scene, a sample every 0.5 s: the first second lacks input history, the last one boxes 1 s ahead.
    assert samples and skipped["short_history"] >= 1 and skipped["no_pose_or_horizon_boxes"] >= 1, skipped
    assert set(skipped) <= {"no_boxes_at_stamp", "no_pose_or_horizon_boxes", "short_history"}


def _write_scene(path, *, tf_after_sweep_s: float, lidar_topic: str = "/lidar_top") -> None:
    """3 s at 20 Hz: the ego drives +x at 5 m/s past a wall, a car drives +y at 4 m/s; each stamp's pose is logged
    ``tf_after_sweep_s`` after its sweep (a localisation that publishes with latency)."""
    import numpy as np

    from selfsup_motion_ros.core.geometry import se3
    from selfsup_motion_ros.core.pose_buffer import StampedTransform
    from selfsup_motion_ros.core.types import BoxSet, Sweep, TrackedBox
    from selfsup_motion_ros.data.bag import BagWriter

    rng = np.random.default_rng(0)
    wall = np.c_[rng.uniform(-10, 30, 3000), np.full(3000, 6.0), rng.uniform(-1.5, 1.0, 3000)]
    car = np.c_[rng.uniform(-2, 2, 400), rng.uniform(-1, 1, 400), rng.uniform(-1.5, 0.0, 400)]
    t0 = 1_700_000_000_000_000_000
    from selfsup_motion_ros.core.topics import TopicsConfig

    with BagWriter(path, topics=TopicsConfig(lidar=lidar_topic)) as bag:
        bag.write_static_transforms({"lidar_top": np.eye(4)}, stamp_ns=t0)
        for i in range(60):
            t, ego_x = t0 + i * 50_000_000, 5.0 * i * 0.05
            car_pos = np.array([ego_x + 0.0 * i + 12.0, -4.0 + 4.0 * i * 0.05, 0.0])
            points = np.r_[wall, car + car_pos] - [ego_x, 0.0, 0.0]
            bag.write_sweep(Sweep(t, "lidar_top", np.c_[points, np.ones(len(points))].astype(np.float32)))
            # The TFMessage is logged at its first transform's stamp: a marker edge later than the pose it carries.
            later = t + int(tf_after_sweep_s * 1e9)
            bag.write_transforms([StampedTransform("map", "logged_at", later, np.eye(4)),
                                  StampedTransform("map", "base_link", t, se3(translation=[ego_x, 0.0, 0.0]))])
            bag.write_boxes(BoxSet(t, "map", [TrackedBox("car", "vehicle.car", se3(translation=car_pos),
                                                         np.array([4.0, 2.0, 1.5]), np.array([0.0, 4.0, 0.0]))]))


def test_poses_logged_after_their_sweeps_still_give_samples(tmp_path):
    config = load_config(overrides={"grid": {"x_range": [-16.0, 16.0], "y_range": [-16.0, 16.0], "cell_size": 0.5}})
    counts = {}
    for latency in (0.0, 0.02):
        path = tmp_path / f"tf-after-{latency}"
        _write_scene(path, tf_after_sweep_s=latency)
        skipped: Counter[str] = Counter()
        samples = list(gt_samples(str(path), config, progress=False, skipped=skipped))
        counts[latency] = [s.stamp_ns for s in samples]
        moving = [s.displacement[1][s.foreground & s.valid] for s in samples]
        assert all(len(m) and abs(float(m[:, 1].mean()) - 4.0) < 0.3 for m in moving), latency  # +y, 4 m in 1 s
    assert len(counts[0.0]) >= 2 and counts[0.02] == counts[0.0]


def test_eval_takes_the_bags_topic_names_from_its_config(tmp_path):
    import json

    import yaml

    from selfsup_motion_ros.cli import main as cli
    from selfsup_motion_ros.core.config import to_dict
    from selfsup_motion_ros.model.builder import zero_flow_model
    from selfsup_motion_ros.training.checkpoint import save_checkpoint

    bag = tmp_path / "other-rig"
    _write_scene(bag, tf_after_sweep_s=0.0, lidar_topic="/points_raw")
    config = load_config(overrides={"grid": {"x_range": [-16.0, 16.0], "y_range": [-16.0, 16.0], "cell_size": 0.5},
                                    "train": {"mode": "zero"}})
    checkpoint = save_checkpoint(tmp_path / "zero", config=to_dict(config), step=0,
                                 model_state=zero_flow_model(config.model, config.grid).state_dict())
    rig = tmp_path / "rig.yaml"
    rig.write_text(yaml.safe_dump({"topics": {"lidar": "/points_raw"}}))
    common = [str(bag), "--checkpoint", str(checkpoint), "--pictures", "0"]
    assert cli(["eval", *common, "--out", str(tmp_path / "eval"), "--config", str(rig)]) == 0
    assert json.loads((tmp_path / "eval" / "metrics.json").read_text())["zero"]["frames"] >= 2
    # Without it the checkpoint's own topic names apply, and the bag has no /lidar_top.
    assert cli(["eval", *common, "--out", str(tmp_path / "eval-default")]) != 0


def test_a_looping_replay_splits_into_passes_where_stamps_go_back():
    from selfsup_motion_ros.evaluation.protocol import split_passes

    arrivals = [(10, "a"), (20, "b"), (30, "c"), (10, "a2"), (30, "c2"), (5, "x")]
    assert split_passes(arrivals) == [{10: "a", 20: "b", 30: "c"}, {10: "a2", 30: "c2"}, {5: "x"}]
    assert split_passes([]) == [{}]


def test_error_breakdown_bands_cells_by_their_distance_to_the_nearest_mover(tmp_path, capsys, monkeypatch):
    """scripts/error_breakdown.py --from movers: bands by the distance to the nearest moving cell."""
    import runpy
    import sys
    from pathlib import Path

    import numpy as np

    from selfsup_motion_ros.core.config import to_dict
    from selfsup_motion_ros.model.builder import zero_flow_model
    from selfsup_motion_ros.training.checkpoint import save_checkpoint

    script = runpy.run_path(str(Path(__file__).parents[1] / "scripts" / "error_breakdown.py"))
    moving = np.zeros((1, 20), bool)
    moving[0, 0] = True
    # 0.5 m cells: 0-1.5 m from the mover under 2 m, 2-3.5 m in 2-4 m, 4-7.5 m in 4-8 m, from 8 m on over 8 m.
    assert script["mover_bands"](moving, 0.5).tolist() == [[0] * 4 + [1] * 4 + [2] * 8 + [3] * 4]
    assert (script["mover_bands"](np.zeros((2, 3), bool), 0.5) == 3).all()
    bag = tmp_path / "wall-and-car"
    _write_scene(bag, tf_after_sweep_s=0.0)
    config = load_config(overrides={"grid": {"x_range": [-16.0, 16.0], "y_range": [-16.0, 16.0], "cell_size": 0.5},
                                    "train": {"mode": "zero"}})
    checkpoint = save_checkpoint(tmp_path / "zero", config=to_dict(config), step=0,
                                 model_state=zero_flow_model(config.model, config.grid).state_dict())
    command = ["error_breakdown.py", str(checkpoint), str(bag), "--group", "fast", "--every", "1"]
    monkeypatch.setattr(sys, "argv", [*command, "--from", "movers"])
    script["main"]()
    out = capsys.readouterr().out
    rows = [line for line in out.splitlines() if "from a mover |" in line]
    # The car moves 6.4 m in 1 s (5 m/s along x, 4 along y): its cells are fast, and movers themselves.
    assert len(rows) == 1 and rows[0].startswith("| under 2 m from a mover | 100.0% |"), out
    # From the ego (the default) the same cells lie about 10-15 m off: the car keeps 12 m ahead of it.
    monkeypatch.setattr(sys, "argv", command)
    script["main"]()
    out = capsys.readouterr().out
    rows = [line for line in out.splitlines() if line.startswith("| ") and " m | " in line]
    assert len(rows) == 1 and rows[0].startswith("| 10-20 m | 100.0% |"), out
