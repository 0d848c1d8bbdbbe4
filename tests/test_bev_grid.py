"""The BEV grid's cell indexing follows OccupancyGrid (row along +y, column along +x)."""

from __future__ import annotations

import numpy as np
import pytest

from selfsup_motion_ros.core.bev import GridConfig


def test_default_grid_is_the_papers():
    grid = GridConfig()
    assert grid.shape == (256, 256)
    assert grid.cell_size == 0.25


def test_cell_of_hand_computed():
    grid = GridConfig(x_range=(-1.0, 1.0), y_range=(-2.0, 2.0), z_range=(-1.0, 1.0), cell_size=0.5)
    assert grid.shape == (8, 4)
    pts = np.array([[-1.0, -2.0, 0.0], [0.74, 1.9, 0.0], [1.0, 0.0, 0.0], [0.0, -2.01, 0.0]])
    row, col = grid.cell_of(pts)
    np.testing.assert_array_equal(row, [0, 7, -1, -1])
    np.testing.assert_array_equal(col, [0, 3, -1, -1])
    np.testing.assert_array_equal(grid.linear_cell_of(pts), [0, 7 * 4 + 3, -1, -1])
    x, y = grid.cell_centres()
    assert (x[0, 0], y[0, 0]) == (-0.75, -1.75)
    assert (x[7, 3], y[7, 3]) == (0.75, 1.75)


def test_crop_includes_height():
    grid = GridConfig()
    inside = grid.in_crop(np.array([[0.0, 0.0, 1.9], [0.0, 0.0, 2.0], [31.9, -32.0, -3.0]]))
    np.testing.assert_array_equal(inside, [True, False, True])


@pytest.mark.parametrize("kwargs, match", [
    (dict(x_range=(1.0, -1.0)), "x_range"),
    (dict(cell_size=0.0), "cell_size"),
    (dict(x_range=(-1.0, 1.1), cell_size=0.25), "whole number"),
])
def test_bad_grid_is_rejected(kwargs, match):
    with pytest.raises(ValueError, match=match):
        GridConfig(**kwargs)


def test_grown_grid_adds_whole_cells_on_every_side():
    grid = GridConfig(x_range=(-4.0, 4.0), y_range=(-2.0, 6.0), z_range=(-3.0, 2.0), cell_size=0.5)
    grown = grid.grown(1.2)  # rounded up to 1.5 m: three cells
    assert grown.x_range == (-5.5, 5.5) and grown.y_range == (-3.5, 7.5) and grown.z_range == grid.z_range
    assert grown.shape == (grid.height + 6, grid.width + 6)
    assert grid.grown(0.0) == grid
    with pytest.raises(ValueError, match="margin >= 0"):
        grid.grown(-1.0)
