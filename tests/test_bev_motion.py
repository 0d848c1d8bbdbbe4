"""Views of predicted BEV motion: speed and moving grids, arrows and colour-coded flow, on hand-built cases."""

from __future__ import annotations

import numpy as np
import pytest

from selfsup_motion_ros.core.bev import GridConfig
from selfsup_motion_ros.core.bev_motion import BevMotion, flow_to_rgb, moving_arrows, moving_grid, speed_grid

pytestmark = pytest.mark.timeout(60)

GRID = GridConfig(x_range=(-1.0, 1.0), y_range=(-1.0, 1.0), z_range=(-1.0, 1.0), cell_size=0.5)  # 4 x 4


def _motion():
    disp = np.zeros((2, 4, 4, 2), np.float32)
    disp[1, 1, 2] = (3.0, 4.0)   # 5 m in 1 s
    disp[0, 1, 2] = (1.5, 2.0)
    disp[1, 3, 0] = (0.2, 0.0)   # 0.2 m/s: static at a 0.5 m/s threshold
    valid = np.zeros((4, 4), bool)
    valid[1, 2] = valid[3, 0] = valid[0, 0] = True
    return BevMotion(stamp_ns=1, frame_id="base_link", grid=GRID, horizons_s=(0.5, 1.0), displacement=disp,
                     valid=valid, checkpoint_id="v1")


def test_speed_and_moving_grids():
    motion = _motion()
    speed = speed_grid(motion, max_speed_mps=10.0)
    assert speed[1, 2] == 50 and speed[3, 0] == 2 and speed[0, 0] == 0 and speed[2, 2] == -1
    moving = moving_grid(motion, min_speed_mps=0.5)
    assert moving[1, 2] == 100 and moving[3, 0] == 0 and moving[2, 2] == -1
    np.testing.assert_allclose(motion.velocity(0.5)[1, 2], (3.0, 4.0))


def test_arrows_start_at_cell_centres():
    starts, ends = moving_arrows(_motion(), stride=2, min_speed_mps=0.5)
    # cell (row 1, col 2) centre: x = -1 + 2.5 * 0.5, y = -1 + 1.5 * 0.5
    np.testing.assert_allclose(starts, [[0.25, -0.25]])
    np.testing.assert_allclose(ends, [[3.25, 3.75]])


def test_flow_colours():
    flow = np.array([[[0.0, 0.0], [1.0, 0.0], [-1.0, 0.0], [np.nan, 0.0], [np.inf, 1.0], [0.0, 1.0]]])
    rgb = flow_to_rgb(flow, max_norm=1.0)
    assert rgb.shape == (1, 6, 3) and rgb.dtype == np.uint8
    assert tuple(rgb[0, 0]) == (255, 255, 255)             # no motion is white
    assert tuple(rgb[0, 1]) == (255, 0, 0)                 # +x at full magnitude is red
    assert tuple(rgb[0, 2]) == (0, 255, 255)               # -x is the opposite hue, cyan
    assert tuple(rgb[0, 3]) == (0, 0, 0)                   # NaN is black
    assert tuple(rgb[0, 4]) == (0, 0, 0)                   # so is inf
    # +y: hue (atan2(-1, 0) / pi + 1) * 3 = 1.5 sextants, halfway from yellow to green: (127.5, 255, 0).
    assert tuple(rgb[0, 5]) == (128, 255, 0)
    half = flow_to_rgb(np.array([[[0.5, 0.0]]]), max_norm=1.0)
    assert tuple(half[0, 0]) == (255, 128, 128)            # half magnitude is half saturated


def test_max_norm_is_honoured_and_longer_vectors_clipped():
    flow = np.array([[[0.5, 0.0], [1.0, 0.0], [4.0, 0.0]]])
    rgb = flow_to_rgb(flow, max_norm=1.0)
    assert tuple(rgb[0, 0]) == (255, 128, 128)             # half of max_norm, not an eighth of the 4.0 vector
    assert tuple(rgb[0, 1]) == tuple(rgb[0, 2]) == (255, 0, 0)  # 4x max_norm is clipped to full saturation
    assert tuple(flow_to_rgb(flow)[0, 1]) == (255, 191, 191)  # default: the largest vector (4.0) is full


def test_invalid_cells_are_black():
    flow = np.full((2, 3, 2), 0.5)
    valid = np.array([[True, False, True], [False, True, True]])
    rgb = flow_to_rgb(flow, max_norm=1.0, valid=valid)
    assert (rgb[~valid] == 0).all() and (rgb[valid] == rgb[0, 0]).all() and rgb[0, 0].tolist() != [0, 0, 0]
    assert (flow_to_rgb(np.zeros((2, 3, 2))) == 255).all()  # no motion anywhere: white, not NaN
    with pytest.raises(ValueError, match=r"valid must be \(H, W\)"):
        flow_to_rgb(flow, valid=valid[:, :2])
    with pytest.raises(ValueError, match="max_norm"):
        flow_to_rgb(flow, max_norm=-1.0)


def test_bad_shapes_and_horizons():
    motion = _motion()
    with pytest.raises(ValueError, match="horizon 2.0"):
        motion.velocity(2.0)
    with pytest.raises(ValueError, match="displacement must be"):
        BevMotion(stamp_ns=1, frame_id="b", grid=GRID, horizons_s=(1.0,), displacement=np.zeros((2, 4, 4, 2)),
                  valid=np.zeros((4, 4), bool))
    with pytest.raises(ValueError, match=r"flow must be \(H, W, 2\)"):
        flow_to_rgb(np.zeros((4, 4)))
