"""Model input: past sweeps of a batch of windows, already in the current ego frame, as one flat point tensor.

A batch of B windows of T sweeps is ``points (N, 4)`` (x, y, z [m], intensity) with ``frame_index (N,)`` =
``b * T + t`` (t = 0 the oldest sweep, T - 1 the current one). The flat layout lets every encoder work with scatter
ops on variable-size sweeps, without padding.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from selfsup_motion_ros.core.bev import GridConfig
from selfsup_motion_ros.core.checks import InputError


def pack_sweeps(windows: Sequence[Sequence[np.ndarray]], *, device: str | torch.device = "cpu"
                ) -> tuple[torch.Tensor, torch.Tensor]:
    """Concatenate B windows of T sweeps into the flat model input.

    Args:
        windows: B sequences of T arrays (N_bt, 4+) float x, y, z [m], intensity in the window's current ego frame,
            oldest sweep first; every window must have the same T.

    Returns:
        points: (N, 4) float32; frame_index: (N,) int64 = b * T + t.
    """
    if not windows:
        raise ValueError("pack_sweeps: got no windows")
    num_frames = len(windows[0])
    chunks, index = [], []
    for b, sweeps in enumerate(windows):
        if len(sweeps) != num_frames:
            raise ValueError(f"pack_sweeps: window {b} has {len(sweeps)} sweeps, window 0 has {num_frames}")
        for t, sweep in enumerate(sweeps):
            sweep = np.asarray(sweep)
            if sweep.ndim != 2 or sweep.shape[1] < 4:
                raise ValueError(f"pack_sweeps: window {b} sweep {t} must be (N, >=4), got shape {sweep.shape}")
            chunks.append(sweep[:, :4].astype(np.float32, copy=False))
            index.append(np.full(len(sweep), b * num_frames + t, dtype=np.int64))
    points = torch.from_numpy(np.concatenate(chunks)).to(device)
    frame_index = torch.from_numpy(np.concatenate(index)).to(device)
    return points, frame_index


def check_points(points: torch.Tensor, frame_index: torch.Tensor, *, num_frames_total: int) -> None:
    """Raise ValueError unless points is (N, >=4) finite and frame_index is (N,) integer in [0, num_frames_total)."""
    if points.ndim != 2 or points.shape[1] < 4:
        raise ValueError(f"points must be (N, >=4) x, y, z, intensity, got shape {tuple(points.shape)}")
    if frame_index.shape != (points.shape[0],):
        raise ValueError(f"frame_index must be ({points.shape[0]},) to match points, got {tuple(frame_index.shape)}")
    if frame_index.dtype not in (torch.int32, torch.int64):
        raise ValueError(f"frame_index must be an integer tensor, got {frame_index.dtype}")
    # One sum first: finite unless some value is NaN / inf (or the sum overflows, then the rows decide).
    bad = None if bool(torch.isfinite(points[:, :4].sum())) else ~torch.isfinite(points[:, :4]).all(dim=1)
    if bad is not None and bool(bad.any()):
        first = int(torch.nonzero(bad)[0, 0])
        raise InputError(f"points hold {int(bad.sum())} non-finite rows (NaN/inf), first at row {first}: "
                         f"{points[first, :4].tolist()}")
    if points.shape[0] and (int(frame_index.min()) < 0 or int(frame_index.max()) >= num_frames_total):
        raise ValueError(f"frame_index must lie in [0, {num_frames_total}), got range "
                         f"[{int(frame_index.min())}, {int(frame_index.max())}]")


def keep_mask(points: torch.Tensor, *, grid: GridConfig,
              ego_box: tuple[float, float, float, float] | None) -> torch.Tensor:
    """(N,) bool: inside the grid's x/y/z crop and, given ``ego_box`` = (x0, x1, y0, y1), off the ego vehicle."""
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    keep = ((x >= grid.x_range[0]) & (x < grid.x_range[1]) & (y >= grid.y_range[0]) & (y < grid.y_range[1])
            & (z >= grid.z_range[0]) & (z < grid.z_range[1]))
    if ego_box is not None:
        x0, x1, y0, y1 = ego_box
        keep &= ~((x >= x0) & (x <= x1) & (y >= y0) & (y <= y1))
    return keep


def linear_cells(points: torch.Tensor, *, grid: GridConfig) -> torch.Tensor:
    """(N,) int64 linear cell index row * width + col of (N, 2+) points inside the x/y crop.

    The tensor counterpart of ``GridConfig.linear_cell_of`` for points that are already on the model's device;
    callers crop first (``keep_mask``), points outside the crop get clamped to the border cells.
    """
    col = torch.floor((points[:, 0] - grid.x_range[0]) / grid.cell_size).long().clamp_(0, grid.width - 1)
    row = torch.floor((points[:, 1] - grid.y_range[0]) / grid.cell_size).long().clamp_(0, grid.height - 1)
    return row * grid.width + col


@dataclass(frozen=True)
class Crop:
    """A square window of the BEV grid per sample, for training on crops of a fully convolutional model.

    Attributes:
        origins: (B, 2) int64 (row, col) of each sample's first crop cell in the full grid.
        size: crop side in cells (divisible by 16 for the STPN).
    """

    origins: torch.Tensor
    size: int

    def __post_init__(self) -> None:
        if self.origins.ndim != 2 or self.origins.shape[1] != 2:
            raise ValueError(f"crop origins must be (B, 2) row, col, got {tuple(self.origins.shape)}")
        if self.size < 16 or self.size % 16:
            raise ValueError(f"crop size must be a multiple of 16 cells, got {self.size}")

    def check(self, grid: GridConfig, batch_size: int) -> None:
        """ValueError unless there is one origin per sample and every crop lies inside ``grid``."""
        if self.origins.shape[0] != batch_size:
            raise ValueError(f"crop has {self.origins.shape[0]} origins for {batch_size} samples")
        if self.size > min(grid.shape):
            raise ValueError(f"crop of {self.size} cells is larger than the {grid.shape} grid")
        if len(self.origins) and (int(self.origins.min()) < 0 or int(self.origins[:, 0].max()) + self.size >
                                  grid.height or int(self.origins[:, 1].max()) + self.size > grid.width):
            raise ValueError(f"crop origins {self.origins.tolist()} put a {self.size}-cell crop outside the "
                             f"{grid.shape} grid")

    def local_cells(self, cells: torch.Tensor, sample: torch.Tensor, *, grid: GridConfig
                    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Full-grid linear cells (N,) of points of samples ``sample`` (N,) -> (N,) bool inside their sample's
        crop and (N,) linear cell row * size + col inside the crop (meaningful where inside)."""
        origin = self.origins.to(cells.device).index_select(0, sample)
        row = torch.div(cells, grid.width, rounding_mode="floor") - origin[:, 0]
        col = cells % grid.width - origin[:, 1]
        inside = (row >= 0) & (row < self.size) & (col >= 0) & (col < self.size)
        return inside, row * self.size + col

    def crop_maps(self, maps: torch.Tensor) -> torch.Tensor:
        """(B, ..., H, W) -> (B, ..., size, size): each sample's window of a full-grid map."""
        return torch.stack([m[..., int(r):int(r) + self.size, int(c):int(c) + self.size]
                            for m, (r, c) in zip(maps, self.origins.tolist())])
