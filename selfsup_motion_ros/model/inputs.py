"""Model input: past sweeps of a batch of windows, already in the current ego frame, as one flat point tensor.

A batch of B windows of T sweeps is ``points (N, 4)`` (x, y, z [m], intensity) with ``frame_index (N,)`` =
``b * T + t`` (t = 0 the oldest sweep, T - 1 the current one). The flat layout lets every encoder work with scatter
ops on variable-size sweeps, without padding.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from selfsup_motion_ros.core.bev import GridConfig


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
    bad = ~torch.isfinite(points[:, :4]).all(dim=1)
    if bool(bad.any()):
        first = int(torch.nonzero(bad)[0, 0])
        raise ValueError(f"points hold {int(bad.sum())} non-finite rows (NaN/inf), first at row {first}: "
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
