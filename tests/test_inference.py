"""The one prediction path: a checkpoint rebuilds its model; predictions match the trained model; bad input fails."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from selfsup_motion_ros.config import load_config
from selfsup_motion_ros.core.config import to_dict
from selfsup_motion_ros.inference import InferenceSettings, MotionPredictor
from selfsup_motion_ros.model.builder import build_model
from selfsup_motion_ros.model.inputs import pack_sweeps
from selfsup_motion_ros.training.checkpoint import save_checkpoint

SMALL = {"grid": {"x_range": [-8.0, 8.0], "y_range": [-8.0, 8.0]}, "model": {"width_mult": 0.125}}


def _frames(seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [np.c_[rng.uniform(-7.5, 7.5, (3000, 2)), rng.uniform(-1.5, 1.5, (3000, 1)),
                  rng.random((3000, 1))].astype(np.float32) for _ in range(3)]


def _trained_checkpoint(tmp_path):
    torch.manual_seed(0)
    config = load_config(overrides=SMALL)
    model = build_model(config.model, config.grid)
    # A few training-mode passes give BatchNorm non-trivial running statistics to fold.
    model.train()
    with torch.no_grad():
        for seed in range(3):
            points, index = pack_sweeps([_frames(seed)])
            model(points, index, 1)
    path = save_checkpoint(tmp_path, model_state=model.state_dict(), config=to_dict(config), step=3)
    return model.eval(), config, path


def test_checkpoint_predictions_match_the_trained_model(tmp_path):
    model, config, path = _trained_checkpoint(tmp_path)
    frames = _frames(7)
    predictor = MotionPredictor.from_checkpoint(path, settings=InferenceSettings(fold_bn=True))
    motion = predictor.predict(frames, stamp_ns=5, frame_id="base_link")
    with torch.no_grad():
        points, index = pack_sweeps([frames])
        expected = model(points, index, 1)[0].permute(0, 2, 3, 1).numpy()
    expected = predictor.hold_ground_still(expected, frames[-1])
    assert motion.displacement.shape == (3, 64, 64, 2)
    assert np.abs(motion.displacement - expected).max() <= 1e-4
    assert motion.checkpoint_id.startswith("motionnet-v000001") and motion.horizons_s == (0.5, 1.0, -0.5)
    # Valid cells are the current sweep's non-empty cells, off the ego vehicle.
    assert motion.valid.sum() > 1000 and not motion.valid[32, 32]


def test_input_offsets_and_bad_input(tmp_path):
    assert load_config().model.input_offsets_s == (-1.0, -0.5, 0.0)
    _, _, path = _trained_checkpoint(tmp_path)
    predictor = MotionPredictor.from_checkpoint(path)
    with pytest.raises(ValueError, match="takes 3 input sweeps"):
        predictor.predict(_frames()[:2], stamp_ns=1, frame_id="base_link")
    with pytest.raises(ValueError, match="precision"):
        InferenceSettings(precision="fp16")


def test_overrides_laid_over_the_checkpoint_config_act_at_inference(tmp_path):
    """A state head's threshold set at load: a higher one holds more cells still (exactly zero)."""
    torch.manual_seed(0)
    config = load_config(overrides={**SMALL, "model": {**SMALL["model"], "motion_state": True}})
    path = save_checkpoint(tmp_path, model_state=build_model(config.model, config.grid).state_dict(),
                           config=to_dict(config), step=0)
    frames = _frames(3)
    moving = {}
    for threshold in (0.1, 0.9):
        predictor = MotionPredictor.from_checkpoint(path, overrides={"model": {"state_threshold": threshold}})
        assert predictor.config.model.state_threshold == threshold
        moving[threshold] = int((np.abs(predictor.predict(frames, stamp_ns=0, frame_id="base_link").displacement)
                                 .sum(axis=(0, 3)) > 0).sum())
    assert moving[0.1] > moving[0.9]
    with pytest.raises(ValueError, match="state_threshold"):
        MotionPredictor.from_checkpoint(path, overrides={"model": {"state_threshold": 1.5}})


def test_cells_of_ground_points_predict_zero(tmp_path):
    _, _, path = _trained_checkpoint(tmp_path)
    rng = np.random.default_rng(4)
    # A flat road at z = -1.8 over the whole grid, and a 2 m box of points standing on it at x, y in [2, 4].
    road = np.c_[rng.uniform(-7.5, 7.5, (6000, 2)), np.full((6000, 1), -1.8) + rng.normal(0, 0.02, (6000, 1))]
    body = np.c_[rng.uniform(2.0, 4.0, (800, 2)), rng.uniform(-1.3, 0.2, (800, 1))]
    frames = [np.c_[np.r_[road, body], rng.random((6800, 1))].astype(np.float32)] * 3
    held = MotionPredictor.from_checkpoint(path)
    free = MotionPredictor.from_checkpoint(path, overrides={"model": {"ground_still_share": 0.0}})
    ground = held.ground_cells(frames[-1])
    assert not free.ground_cells(frames[-1]).any()
    grid = held.config.grid
    row, col = grid.cell_of(np.array([[3.0, 3.0, 0.0]]))
    assert not ground[row[0], col[0]]                    # the box's cells are not ground
    assert ground.mean() > 0.5                           # the open road is
    a = held.predict(frames, stamp_ns=1, frame_id="base_link").displacement
    b = free.predict(frames, stamp_ns=1, frame_id="base_link").displacement
    assert np.all(a[:, ground] == 0) and np.abs(b[:, ground]).max() > 0
    np.testing.assert_array_equal(a[:, ~ground], b[:, ~ground])
