"""BEV augmentation for training samples: the eight rotations by multiples of 90 degrees and mirror images about
the ego's x axis. They map the grid's cells onto cells exactly (the grid is centred on the ego), so points, masks,
pieces and ground-truth grids stay consistent: points and displacement vectors are transformed by the same 2 x 2
matrix, cell maps are re-indexed.
"""

from __future__ import annotations

import dataclasses
from functools import lru_cache

import numpy as np

from selfsup_motion_ros.core.bev import GridConfig
from selfsup_motion_ros.training.samples import TrainingSample

NUM_TRANSFORMS = 8


def dihedral_matrix(index: int) -> np.ndarray:
    """(2, 2) float64 of transform ``index`` in [0, 8): rotation by (index % 4) * 90 deg, then a mirror
    (y -> -y) when index >= 4."""
    if not 0 <= index < NUM_TRANSFORMS:
        raise ValueError(f"transform index must be in [0, {NUM_TRANSFORMS}), got {index}")
    c, s = [(1, 0), (0, 1), (-1, 0), (0, -1)][index % 4]
    rotation = np.array([[c, -s], [s, c]], dtype=np.float64)
    return (np.diag([1.0, -1.0]) @ rotation) if index >= 4 else rotation


def check_symmetric(grid: GridConfig) -> None:
    """ValueError unless the grid is square and centred on the ego (what exact cell mapping needs)."""
    if not (grid.x_range[0] == -grid.x_range[1] == grid.y_range[0] == -grid.y_range[1] and
            grid.width == grid.height):
        raise ValueError(f"BEV augmentation needs a square grid centred on the ego, got x {grid.x_range}, "
                         f"y {grid.y_range}")


@lru_cache(maxsize=64)
def _cell_map(grid: GridConfig, index: int) -> np.ndarray:
    """(H * W,) int64: the new linear cell of every old linear cell under transform ``index``."""
    h, w = grid.shape
    rows, cols = np.divmod(np.arange(h * w), w)
    # Cell centres in units of half cells, relative to the grid centre: odd integers, mapped exactly.
    centres = np.stack([2 * cols - (w - 1), 2 * rows - (h - 1)], axis=1).astype(np.float64)
    moved = centres @ dihedral_matrix(index).T
    new_cols = ((moved[:, 0] + (w - 1)) / 2).round().astype(np.int64)
    new_rows = ((moved[:, 1] + (h - 1)) / 2).round().astype(np.int64)
    return new_rows * w + new_cols


# Cells are half-open, [a, b): negating an axis turns that into (-b, -a], so a point on a cell border would land in
# the neighbouring cell. Shifting the negated axes down by 1 mm keeps it in the cell its border belongs to; windows
# store points in whole centimetres, so no point lies within 1 mm above a border.
_BORDER_SHIFT_M = 1e-3


def _move_points(points: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    out = points.copy()
    moved = points[:, :2].astype(np.float64) @ matrix.T
    moved -= _BORDER_SHIFT_M * (matrix.sum(axis=1) < 0)
    out[:, :2] = moved.astype(points.dtype)
    return out


def augment_sample(sample: TrainingSample, index: int, *, grid: GridConfig) -> TrainingSample:
    """``sample`` under dihedral transform ``index`` (0 = unchanged): every point of the window (loss frames and
    model inputs), the ground-truth cells (on the sample's own ground-truth grid) and displacements, and the cluster
    registration if attached; ``grid`` is the model's, which must be centred too."""
    if index == 0:
        return sample
    check_symmetric(grid)
    check_symmetric(sample.gt_grid)
    matrix = dihedral_matrix(index)
    w = sample.window
    window = dataclasses.replace(w, frame_points=[_move_points(p, matrix) for p in w.frame_points],
                                 input_points=[_move_points(p, matrix) for p in w.input_points])
    displacement = (sample.gt_displacement.astype(np.float64) @ matrix.T).astype(np.float32)
    registered = None if sample.registered is None else (sample.registered @ matrix.T).astype(np.float32)
    return dataclasses.replace(sample, window=window, gt_cells=_cell_map(sample.gt_grid, index)[sample.gt_cells],
                               gt_displacement=displacement, registered=registered)
