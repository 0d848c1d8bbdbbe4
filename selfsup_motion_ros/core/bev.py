"""The BEV grid: which cell of the ego-centred bird's-eye-view map a point falls in.

Layout follows nav_msgs/OccupancyGrid: cell (row, col) spans x in [x_min + col*cell_size, ...) and
y in [y_min + row*cell_size, ...), so rows run along +y and columns along +x of the ego (base_link) frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class GridConfig:
    """Crop and cell size of the BEV map, in metres in the current ego frame (paper: 64 m square, 0.25 m cells)."""

    x_range: tuple[float, float] = (-32.0, 32.0)
    y_range: tuple[float, float] = (-32.0, 32.0)
    z_range: tuple[float, float] = (-3.0, 2.0)
    cell_size: float = 0.25

    def __post_init__(self) -> None:
        for name in ("x_range", "y_range", "z_range"):
            lo, hi = getattr(self, name)
            if not hi > lo:
                raise ValueError(f"grid {name} must be (low, high) with high > low, got {(lo, hi)}")
            object.__setattr__(self, name, (float(lo), float(hi)))
        if self.cell_size <= 0:
            raise ValueError(f"grid cell_size must be > 0 m, got {self.cell_size}")
        for name in ("x_range", "y_range"):
            lo, hi = getattr(self, name)
            cells = (hi - lo) / self.cell_size
            if abs(cells - round(cells)) > 1e-6:
                raise ValueError(f"grid {name} {(lo, hi)} is not a whole number of {self.cell_size} m cells")

    @property
    def width(self) -> int:
        """Number of columns (cells along x)."""
        return int(round((self.x_range[1] - self.x_range[0]) / self.cell_size))

    @property
    def height(self) -> int:
        """Number of rows (cells along y)."""
        return int(round((self.y_range[1] - self.y_range[0]) / self.cell_size))

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, cols) = (height, width)."""
        return self.height, self.width

    def grown(self, margin: float) -> GridConfig:
        """The grid with its x/y crop grown by ``margin`` [m] on every side, rounded up to whole cells."""
        if not margin >= 0:
            raise ValueError(f"a grid grows by a margin >= 0 m, got {margin}")
        m = math.ceil(margin / self.cell_size - 1e-9) * self.cell_size
        return GridConfig(x_range=(self.x_range[0] - m, self.x_range[1] + m),
                          y_range=(self.y_range[0] - m, self.y_range[1] + m), z_range=self.z_range,
                          cell_size=self.cell_size)

    def in_crop(self, points: np.ndarray) -> np.ndarray:
        """(N,) bool: which of the (N, 3+) points lie inside the x/y/z crop."""
        x, y, z = points[:, 0], points[:, 1], points[:, 2]
        return (
            (x >= self.x_range[0]) & (x < self.x_range[1])
            & (y >= self.y_range[0]) & (y < self.y_range[1])
            & (z >= self.z_range[0]) & (z < self.z_range[1])
        )

    def cell_of(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(row, col) int64 indices of (N, 2+) points; points outside the x/y crop get -1 in both."""
        col = np.floor((points[:, 0] - self.x_range[0]) / self.cell_size).astype(np.int64)
        row = np.floor((points[:, 1] - self.y_range[0]) / self.cell_size).astype(np.int64)
        outside = (col < 0) | (col >= self.width) | (row < 0) | (row >= self.height)
        col[outside] = -1
        row[outside] = -1
        return row, col

    def linear_cell_of(self, points: np.ndarray) -> np.ndarray:
        """(N,) int64 linear cell index row * width + col (OccupancyGrid order); -1 outside the crop."""
        row, col = self.cell_of(points)
        return np.where(row >= 0, row * self.width + col, -1)

    def cell_centres(self) -> tuple[np.ndarray, np.ndarray]:
        """(H, W) x and y of every cell centre in metres."""
        xs = self.x_range[0] + (np.arange(self.width) + 0.5) * self.cell_size
        ys = self.y_range[0] + (np.arange(self.height) + 0.5) * self.cell_size
        x, y = np.meshgrid(xs, ys)
        return x, y
