"""The predictor's hot path as it was before it was profiled (revision e58027c), in the places that changed since:
the baseline of ``bench_predict_path.py``. Not used by the package."""

from __future__ import annotations

import contextlib

import numpy as np
import torch

from selfsup_motion_ros.core.checks import InputError
from selfsup_motion_ros.inference import MotionPredictor
from selfsup_motion_ros.labels import ground
from selfsup_motion_ros.labels.config import GroundConfig
from selfsup_motion_ros.model.inputs import keep_mask, linear_cells
from selfsup_motion_ros.model.pillars import PillarFeatureNet, _order_key


def previous_point_features(points, pillar, cell, *, num_pillars, grid):
    xyz = points[:, :3]
    sums = xyz.new_zeros(num_pillars, 3).index_add_(0, pillar, xyz)
    counts = xyz.new_zeros(num_pillars).index_add_(0, pillar, torch.ones_like(xyz[:, 0]))
    mean = sums[pillar] / counts[pillar, None]
    centre_x = grid.x_range[0] + ((cell % grid.width).to(xyz.dtype) + 0.5) * grid.cell_size
    row = torch.div(cell, grid.width, rounding_mode="floor")
    centre_y = grid.y_range[0] + (row.to(xyz.dtype) + 0.5) * grid.cell_size
    centre_offset = torch.stack([xyz[:, 0] - centre_x, xyz[:, 1] - centre_y], dim=1)
    return torch.cat([points[:, :4], xyz - mean, centre_offset], dim=1)


class PreviousPillarNet(PillarFeatureNet):
    """The pillar net's hot path as it was: a finiteness test per row, two compactions, ranking by two stable
    sorts, ReLU per point, contiguous maps (no crops: inference only)."""

    def pillar_inputs(self, points, frame_index, batch_size, *, crop=None):
        bad = ~torch.isfinite(points[:, :4]).all(dim=1)
        if bool(bad.any()):
            raise InputError("non-finite points")
        keep = keep_mask(points, grid=self.grid, ego_box=self.ego_box)
        points, frame_index = points[keep, :4], frame_index[keep].long()
        cell = linear_cells(points, grid=self.grid)
        height, width = self.grid.shape
        pillar = frame_index * (height * width) + cell
        num_pillars = batch_size * self.num_frames * height * width
        kept = self._kept_points(points, pillar, num_pillars=num_pillars)
        points, pillar, cell = points[kept], pillar[kept], cell[kept]
        return previous_point_features(points, pillar, cell, num_pillars=num_pillars, grid=self.grid), pillar, \
            (height, width)

    def _kept_points(self, points, pillar, *, num_pillars):
        kept = torch.ones_like(pillar, dtype=torch.bool)
        crowded = torch.bincount(pillar, minlength=num_pillars)[pillar] > self.max_points_per_pillar
        if bool(crowded.any()):
            rows = torch.nonzero(crowded).flatten()
            sub, key = pillar[rows], _order_key(points[rows])
            by_key = torch.argsort(key, stable=True)
            by_pillar = by_key[torch.argsort(sub[by_key], stable=True)]
            _, counts = torch.unique_consecutive(sub[by_pillar], return_counts=True)
            starts = torch.cumsum(counts, 0) - counts
            rank = torch.empty_like(sub)
            rank[by_pillar] = torch.arange(len(sub)) - torch.repeat_interleave(starts, counts)
            kept[rows[rank >= self.max_points_per_pillar]] = False
        return kept

    def encode(self, features, pillar, *, batch_size, height, width):
        canvas = features.new_zeros(1, self.out_channels).expand(batch_size * self.num_frames * height * width, -1)
        features = torch.relu(self.norm(self.linear(features)))
        canvas = canvas.scatter_reduce(0, pillar[:, None].expand_as(features), features, reduce="amax")
        return self._to_maps(canvas, batch_size, height, width).contiguous()


class PreviousPredictor(MotionPredictor):
    """The predictor's current-sweep cells as they were: a numpy round trip and a second cell computation."""

    def _kept_cells(self, current):
        grid = self.config.grid
        pts = torch.from_numpy(np.ascontiguousarray(current[:, :3], dtype=np.float32))
        kept = current[keep_mask(pts, grid=grid, ego_box=self.config.model.ego_box).numpy()]
        cells = grid.linear_cell_of(kept)
        return kept[cells >= 0], cells[cells >= 0]


def previous_neighbour_median(height: np.ndarray) -> np.ndarray:
    padded = np.pad(height, 1, constant_values=np.nan)
    rows, cols = height.shape
    stack = np.stack([padded[1 + dr:1 + dr + rows, 1 + dc:1 + dc + cols]
                      for dr in (-1, 0, 1) for dc in (-1, 0, 1) if (dr, dc) != (0, 0)])
    out = np.full(height.shape, np.nan)
    has = np.any(np.isfinite(stack), axis=0)
    out[has] = np.nanmedian(stack[:, has], axis=0)
    return out


def previous_interpolate(grid: np.ndarray, fx: np.ndarray, fy: np.ndarray) -> np.ndarray:
    rows, cols = grid.shape
    x0 = np.clip(np.floor(fx).astype(np.int64), 0, cols - 1)
    y0 = np.clip(np.floor(fy).astype(np.int64), 0, rows - 1)
    x1, y1 = np.minimum(x0 + 1, cols - 1), np.minimum(y0 + 1, rows - 1)
    ax, ay = np.clip(fx - x0, 0, 1), np.clip(fy - y0, 0, 1)
    total, weight = np.zeros(len(fx)), np.zeros(len(fx))
    for yy, xx, w in ((y0, x0, (1 - ax) * (1 - ay)), (y0, x1, ax * (1 - ay)), (y1, x0, (1 - ax) * ay),
                      (y1, x1, ax * ay)):
        value = grid[yy, xx]
        ok = np.isfinite(value)
        total[ok] += w[ok] * value[ok]
        weight[ok] += w[ok]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(weight > 1e-9, total / weight, np.nan)


def previous_ground_heights(points: np.ndarray, *, config: GroundConfig) -> np.ndarray:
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
    neighbours = previous_neighbour_median(grid)
    with np.errstate(invalid="ignore"):
        raised = grid > neighbours + config.max_step
    grid = np.where(np.isnan(grid) | raised, neighbours, grid)
    centre = scaled - lo - 0.5                     # continuous index relative to cell centres
    return previous_interpolate(grid, centre[:, 0], centre[:, 1])


def previous_classify_ground(points: np.ndarray, *, config: GroundConfig) -> tuple[np.ndarray, np.ndarray]:
    ground_z = previous_ground_heights(points, config=config)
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


@contextlib.contextmanager
def previous_ground():
    """The ground estimate as it was (``labels.ground.classify_ground`` is looked up at call time)."""
    saved = ground.classify_ground
    ground.classify_ground = previous_classify_ground
    try:
        yield
    finally:
        ground.classify_ground = saved
