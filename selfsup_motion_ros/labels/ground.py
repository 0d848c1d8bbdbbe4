"""Ground points by height, following slopes: a low height percentile per coarse BEV cell, checked against its
neighbours so that a cell filled by a car's body does not raise the ground there."""

from __future__ import annotations

import numpy as np

from selfsup_motion_ros.labels.config import GroundConfig


def _neighbour_median(height: np.ndarray) -> np.ndarray:
    """(R, C) NaN-aware median of the 8 neighbours of every cell (NaN where none has a value)."""
    padded = np.pad(height, 1, constant_values=np.nan)
    rows, cols = height.shape
    shifts = [padded[1 + dr:1 + dr + rows, 1 + dc:1 + dc + cols]
              for dr in (-1, 0, 1) for dc in (-1, 0, 1) if (dr, dc) != (0, 0)]
    stack = np.stack(shifts)
    out = np.full(height.shape, np.nan)
    has = np.any(np.isfinite(stack), axis=0)
    out[has] = np.nanmedian(stack[:, has], axis=0)
    return out


def _interpolate(grid: np.ndarray, fx: np.ndarray, fy: np.ndarray) -> np.ndarray:
    """Bilinear interpolation of an (R, C) grid with NaNs at continuous (column fx, row fy) positions; NaN corners
    get no weight, so the estimate falls back to the valid neighbours."""
    rows, cols = grid.shape
    x0 = np.clip(np.floor(fx).astype(np.int64), 0, cols - 1)
    y0 = np.clip(np.floor(fy).astype(np.int64), 0, rows - 1)
    x1, y1 = np.minimum(x0 + 1, cols - 1), np.minimum(y0 + 1, rows - 1)
    ax, ay = np.clip(fx - x0, 0, 1), np.clip(fy - y0, 0, 1)
    total = np.zeros(len(fx))
    weight = np.zeros(len(fx))
    for yy, xx, w in ((y0, x0, (1 - ax) * (1 - ay)), (y0, x1, ax * (1 - ay)), (y1, x0, (1 - ax) * ay),
                      (y1, x1, ax * ay)):
        value = grid[yy, xx]
        ok = np.isfinite(value)
        total[ok] += w[ok] * value[ok]
        weight[ok] += w[ok]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(weight > 1e-9, total / weight, np.nan)


def ground_heights(points: np.ndarray, *, config: GroundConfig) -> np.ndarray:
    """(N,) ground height [m] under each of the (N, 3+) points (ego frame, z up); NaN where no cell near it has
    enough points.

    Each coarse cell's low height percentile is its ground height at the cell centre (cells standing out from their
    neighbours by more than ``max_step``, or with too few points, take the neighbours' median); the height under a
    point is interpolated bilinearly between cell centres, which follows slopes without a step at cell edges.
    """
    if points.ndim != 2 or points.shape[1] < 3:
        raise ValueError(f"points must be (N, >=3), got shape {points.shape}")
    if len(points) == 0:
        return np.zeros(0)
    scaled = points[:, :2] / config.cell_size
    xy = np.floor(scaled).astype(np.int64)
    lo = xy.min(axis=0)
    ij = xy - lo
    cols, rows = ij.max(axis=0) + 1
    cell = ij[:, 1] * cols + ij[:, 0]
    z = points[:, 2].astype(np.float64)
    # By cell, then by height within the cell: one sort of a combined key (2.5x faster than a lexsort).
    span = z.max() - z.min() + 1.0
    order = np.argsort(cell * span + (z - z.min()))
    sorted_cells = cell[order]
    starts = np.flatnonzero(np.r_[True, sorted_cells[1:] != sorted_cells[:-1]])
    cells, counts = sorted_cells[starts], np.diff(np.r_[starts, len(order)])
    pos = starts + np.round(config.percentile / 100.0 * (counts - 1)).astype(np.int64)
    per_cell = np.full(rows * cols, np.nan)
    per_cell[cells] = np.where(counts >= config.min_points, z[order][pos], np.nan)
    grid = per_cell.reshape(rows, cols)
    neighbours = _neighbour_median(grid)
    with np.errstate(invalid="ignore"):
        raised = grid > neighbours + config.max_step
    grid = np.where(np.isnan(grid) | raised, neighbours, grid)
    centre = scaled - lo - 0.5                     # continuous index relative to cell centres
    return _interpolate(grid, centre[:, 0], centre[:, 1])


def classify_ground(points: np.ndarray, *, config: GroundConfig) -> tuple[np.ndarray, np.ndarray]:
    """Ground and low points of (N, 3+) points [m].

    Returns:
        ground: (N,) bool, static ground for the mask;
        low: (N,) bool, at most ``config.max_height`` above the local ground estimate (kept out of rigid pieces).

    With ``config.object_height`` > 0, a low point is not ground where its fine BEV cell (``config.object_cell``)
    also holds a point higher than that above the ground: it is the base of an object standing there (a car's
    bumper and wheels, a pedestrian's feet), which moves with the object; its flow decides.
    """
    ground_z = ground_heights(points, config=config)
    with np.errstate(invalid="ignore"):
        above = points[:, 2] - ground_z
        low = above <= config.max_height
    if config.object_height <= 0 or not low.any():
        return low, low
    fine = np.floor(points[:, :2] / config.object_cell).astype(np.int64)
    fine -= fine.min(axis=0)
    cell = fine[:, 1] * (fine[:, 0].max() + 1) + fine[:, 0]
    top = np.full(cell.max() + 1, -np.inf)       # dense over the sweep's extent: 0.6 M cells for +-100 m
    np.maximum.at(top, cell, np.nan_to_num(above, nan=-np.inf))
    return low & (top[cell] <= config.object_height), low


def ground_mask(points: np.ndarray, *, config: GroundConfig) -> np.ndarray:
    """(N,) bool ground points of (N, 3+) points [m] (see ``classify_ground``)."""
    return classify_ground(points, config=config)[0]


def ground_cells(points: np.ndarray, cells: np.ndarray, num_cells: int, *, share: float,
                 config: GroundConfig) -> np.ndarray:
    """(num_cells,) bool: cells holding points of which at least ``share`` are ground (``ground_mask``).

    Args:
        points: (N, 3+) points [m] of one sweep, ego frame, z up; cells: (N,) their linear cells in
            [0, num_cells); share: in (0, 1], 1 = every point of the cell is ground.
    """
    if not 0.0 < share <= 1.0:
        raise ValueError(f"ground share must be in (0, 1], got {share}")
    if cells.shape != (len(points),):
        raise ValueError(f"cells must be ({len(points)},), got {cells.shape}")
    ground = ground_mask(points, config=config)
    count = np.bincount(cells, minlength=num_cells)
    on_ground = np.bincount(cells, weights=ground, minlength=num_cells)
    return (count > 0) & (on_ground >= share * count - 1e-9)
