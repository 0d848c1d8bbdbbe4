"""MotionNet's BEV input: binary occupancy of height bins per sweep (13 bins of 0.4 m over z in [-3, 2) m)."""

from __future__ import annotations

import math

import torch
from torch import nn

from selfsup_motion_ros.core.bev import GridConfig
from selfsup_motion_ros.model.inputs import Crop, check_points, keep_mask, linear_cells


def num_height_bins(grid: GridConfig, height_bin_size: float) -> int:
    """Height bins covering the grid's z range (the last bin may be partly outside it; MotionNet: 13)."""
    if not height_bin_size > 0:
        raise ValueError(f"height_bin_size must be > 0 m, got {height_bin_size}")
    return math.ceil((grid.z_range[1] - grid.z_range[0]) / height_bin_size - 1e-9)


class OccupancyEncoder(nn.Module):
    """Flat points of B windows x T sweeps -> (B, T, Z, H, W) float 0/1 occupancy; no learned parameters.

    Args (keyword-only):
        grid: crop and cells. num_frames: T (MotionNet 5). height_bin_size: [m] (0.4 -> Z = 13 for z in [-3, 2)).
        ego_box: (x0, x1, y0, y1) [m] removed, or None.
    """

    def __init__(self, *, grid: GridConfig, num_frames: int, height_bin_size: float = 0.4,
                 ego_box: tuple[float, float, float, float] | None = None) -> None:
        super().__init__()
        self.grid = grid
        self.num_frames = num_frames
        self.height_bin_size = height_bin_size
        self.num_bins = num_height_bins(grid, height_bin_size)
        self.ego_box = ego_box

    @property
    def out_channels(self) -> int:
        return self.num_bins

    def forward(self, points: torch.Tensor, frame_index: torch.Tensor, batch_size: int, *,
                crop: Crop | None = None) -> torch.Tensor:
        """points: (N, 4) x, y, z [m], intensity; frame_index: (N,) b * T + t -> (B, T, Z, H, W), or
        (B, T, Z, S, S) of each sample's ``crop`` window."""
        num_maps = batch_size * self.num_frames
        check_points(points, frame_index, num_frames_total=num_maps)
        keep = keep_mask(points, grid=self.grid, ego_box=self.ego_box)
        points, frame_index = points[keep], frame_index[keep].long()
        height, width = self.grid.shape
        cell = linear_cells(points, grid=self.grid)
        if crop is not None:
            crop.check(self.grid, batch_size)
            inside, cell = crop.local_cells(cell, torch.div(frame_index, self.num_frames, rounding_mode="floor"),
                                            grid=self.grid)
            points, frame_index, cell = points[inside], frame_index[inside], cell[inside]
            height = width = crop.size
        z_bin = torch.floor((points[:, 2] - self.grid.z_range[0]) / self.height_bin_size).long()
        z_bin = z_bin.clamp_(0, self.num_bins - 1)
        flat = (frame_index * self.num_bins + z_bin) * (height * width) + cell
        occupancy = points.new_zeros(num_maps * self.num_bins * height * width)
        occupancy[flat] = 1.0
        return occupancy.view(batch_size, self.num_frames, self.num_bins, height, width)
