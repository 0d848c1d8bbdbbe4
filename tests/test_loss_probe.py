"""The loss probe (training.loss_probe): a free flow field fitted to the self-supervised loss, on hand-made windows
whose true motion is known."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from selfsup_motion_ros.core.bev import GridConfig
from selfsup_motion_ros.model.config import LossConfig
from selfsup_motion_ros.model.losses import SelfSupervisedLoss
from selfsup_motion_ros.labels.window import LabelledWindow
from selfsup_motion_ros.training.batches import collate_windows
from selfsup_motion_ros.training.loss_probe import fit_free_flow

GRID = GridConfig(x_range=(-8.0, 8.0), y_range=(-8.0, 8.0), cell_size=0.5)  # 32 x 32 cells
HORIZONS = (0.5, 1.0, -0.5)  # frames +1, +2, -1 of 0.5 s


def moving_cluster(step_m: float) -> LabelledWindow:
    """A rigid 2 m x 1 m cluster of points (one per 0.5 m cell) moving ``step_m`` along +x per 0.5 s frame."""
    xs, ys = np.meshgrid(np.arange(4) * 0.5 + 0.25, np.arange(2) * 0.5 + 0.25)
    base = np.stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)], axis=1)
    return LabelledWindow.from_steps({t: (base + [t * step_m, 0.0, 0.0], np.ones(len(base), bool)) for t in (0, 1, 2, -1)},
                                     pieces=np.zeros(len(base), np.int64))


def cells_of(window: LabelledWindow) -> tuple[np.ndarray, np.ndarray]:
    return GRID.cell_of(window.frame_points[0])


def loss_and_batch(window: LabelledWindow, **loss_kwargs):
    config = LossConfig(**loss_kwargs)
    return SelfSupervisedLoss(config, horizons_s=HORIZONS), collate_windows([window], frames=config.frames, grid=GRID)


def test_a_small_rigid_motion_is_the_optimum_found_from_zero():
    window = moving_cluster(0.1)  # under half the point spacing at every frame (0.2 m at +2), so every nearest pair is the true one
    loss, batch = loss_and_batch(window)
    fit = fit_free_flow(loss, batch, init=torch.zeros(1, 3, 2, *GRID.shape), steps=400, lr=0.02)
    rows, cols = cells_of(window)
    found = fit.flow[0][:, :, rows, cols].numpy()  # (K, 2, points)
    for k, steps in enumerate((1, 2, -1)):
        np.testing.assert_allclose(found[k, 0], 0.1 * steps, atol=0.02)
        np.testing.assert_allclose(found[k, 1], 0.0, atol=0.02)
    assert fit.losses[1]["total"] < 0.05 * fit.losses[0]["total"]


def test_a_motion_beyond_the_clip_distance_gives_no_pull_at_all():
    window = moving_cluster(3.0)  # 3 m per frame, the clip is 0.5 m: every nearest pair is clipped
    loss, batch = loss_and_batch(window, chamfer_max_distance=0.5)
    fit = fit_free_flow(loss, batch, init=torch.zeros(1, 3, 2, *GRID.shape), steps=50, lr=0.05)
    assert float(fit.flow.abs().max()) == 0.0
    assert fit.losses[0]["total"] == pytest.approx(fit.losses[1]["total"])
    assert fit.losses[0]["chamfer"] == pytest.approx(2 * 0.5 ** 2)  # both directions at the clip, squared


def test_bad_fit_settings_are_refused():
    loss, batch = loss_and_batch(moving_cluster(0.3))
    with pytest.raises(ValueError, match="steps >= 1"):
        fit_free_flow(loss, batch, init=torch.zeros(1, 3, 2, *GRID.shape), steps=0)
    with pytest.raises(ValueError, match="lr > 0"):
        fit_free_flow(loss, batch, init=torch.zeros(1, 3, 2, *GRID.shape), lr=-1.0)
