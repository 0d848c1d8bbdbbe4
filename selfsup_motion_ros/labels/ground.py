"""Ground points by height, following slopes: a low height percentile per coarse BEV cell, checked against its
neighbours so that a cell filled by a car's body does not raise the ground there."""

from __future__ import annotations

import numpy as np

from selfsup_motion_ros.labels.config import GroundConfig


def _neighbour_median(height: np.ndarray) -> np.ndarray:
    """(R, C) NaN-aware median of the 8 neighbours of every cell (NaN where none has a value)."""
    padded = np.pad(height, 1, constant_values=np.nan)
    rows, cols = height.shape
    shifts = [padded[1 + dr:1 + dr + rows, 1 + dc:1 + dc + cols].ravel()
              for dr in (-1, 0, 1) for dc in (-1, 0, 1) if (dr, dc) != (0, 0)]
    # Sorting puts NaNs last, so the median of a cell's k values sits at positions (k - 1) // 2 and k // 2
    # (np.nanmedian's result, 10x faster on these short columns).
    stack = np.sort(np.stack(shifts), axis=0)
    valid = np.count_nonzero(np.isfinite(stack), axis=0)
    column = np.arange(stack.shape[1])
    lower, upper = stack[np.maximum(valid - 1, 0) // 2, column], stack[valid // 2, column]
    return np.where(valid > 0, 0.5 * (lower + upper), np.nan).reshape(rows, cols)


def _interpolate(grid: np.ndarray, fx: np.ndarray, fy: np.ndarray) -> np.ndarray:
    """Bilinear interpolation of an (R, C) grid with NaNs at continuous (column fx, row fy) positions; NaN corners
    get no weight, so the estimate falls back to the valid neighbours."""
    rows, cols = grid.shape
    x0 = np.clip(np.floor(fx).astype(np.int64), 0, cols - 1)
    y0 = np.clip(np.floor(fy).astype(np.int64), 0, rows - 1)
    x1, y1 = np.minimum(x0 + 1, cols - 1), np.minimum(y0 + 1, rows - 1)
    ax, ay = np.clip(fx - x0, 0, 1), np.clip(fy - y0, 0, 1)
    valid = np.isfinite(grid).ravel()
    value = np.where(valid, grid.ravel(), 0.0)
    total = np.zeros(len(fx))
    weight = np.zeros(len(fx))
    for yy, xx, w in ((y0, x0, (1 - ax) * (1 - ay)), (y0, x1, ax * (1 - ay)), (y1, x0, (1 - ax) * ay),
                      (y1, x1, ax * ay)):
        corner = yy * cols + xx
        total += w * value[corner]
        weight += w * valid[corner]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(weight > 1e-9, total / weight, np.nan)


def _columns(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """x, y, z of (N, 3+) points as contiguous float64 columns (strided (N, 2) arithmetic is 3x slower)."""
    return tuple(np.ascontiguousarray(points[:, i], dtype=np.float64) for i in range(3))


def _cells(x: np.ndarray, y: np.ndarray, size: float) -> tuple[np.ndarray, int, int, float, float]:
    """(N,) linear cell of x, y [m] on a grid of ``size`` [m] cells spanning the points, the grid's (rows, cols)
    and its first cell's (column, row) in cells from the origin."""
    col, row = np.floor(x / size), np.floor(y / size)
    col0, row0 = col.min(), row.min()
    col, row = (col - col0).astype(np.int64), (row - row0).astype(np.int64)
    cols = int(col.max()) + 1
    return row * cols + col, int(row.max()) + 1, cols, col0, row0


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
    return _ground_heights(*_columns(points), config=config)


def _ground_heights(x: np.ndarray, y: np.ndarray, z: np.ndarray, *, config: GroundConfig) -> np.ndarray:
    """``ground_heights`` of N >= 1 points given as (N,) float64 columns."""
    cell, rows, cols, col0, row0 = _cells(x, y, config.cell_size)
    # By cell, then by height within the cell: one sort of a combined key (2.5x faster than a lexsort).
    low = z.min()
    order = np.argsort(cell * (z.max() - low + 1.0) + (z - low))
    sorted_cells = cell[order]
    starts = np.flatnonzero(np.r_[True, sorted_cells[1:] != sorted_cells[:-1]])
    cells, counts = sorted_cells[starts], np.diff(np.r_[starts, len(order)])
    pos = starts + np.round(config.percentile / 100.0 * (counts - 1)).astype(np.int64)
    per_cell = np.full(rows * cols, np.nan)
    per_cell[cells] = np.where(counts >= config.min_points, z[order[pos]], np.nan)
    grid = per_cell.reshape(rows, cols)
    neighbours = _neighbour_median(grid)
    with np.errstate(invalid="ignore"):
        raised = grid > neighbours + config.max_step
    grid = np.where(np.isnan(grid) | raised, neighbours, grid)
    # Continuous (column, row) relative to the cell centres.
    return _interpolate(grid, x / config.cell_size - col0 - 0.5, y / config.cell_size - row0 - 0.5)


def classify_ground(points: np.ndarray, *, config: GroundConfig) -> tuple[np.ndarray, np.ndarray]:
    """Ground and low points of (N, 3+) points [m].

    Returns:
        ground: (N,) bool, static ground for the mask;
        low: (N,) bool, at most ``config.max_height`` above the local ground estimate (kept out of rigid pieces).

    With ``config.object_height`` > 0, a low point is not ground where its fine BEV cell (``config.object_cell``)
    also holds a point higher than that above the ground: it is the base of an object standing there (a car's
    bumper and wheels, a pedestrian's feet), which moves with the object; its flow decides.
    """
    if points.ndim != 2 or points.shape[1] < 3:
        raise ValueError(f"points must be (N, >=3), got shape {points.shape}")
    if len(points) == 0:
        return np.zeros(0, bool), np.zeros(0, bool)
    x, y, z = _columns(points)
    with np.errstate(invalid="ignore"):
        above = z - _ground_heights(x, y, z, config=config)
        low = above <= config.max_height
    if config.object_height <= 0 or not low.any():
        return low, low
    cell, rows, cols, _, _ = _cells(x, y, config.object_cell)
    top = np.full(rows * cols, -np.inf)       # dense over the sweep's extent: 0.6 M cells for +-100 m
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
