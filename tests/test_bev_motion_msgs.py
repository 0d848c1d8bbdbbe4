"""Predictor output messages from a BevMotion: valid messages of both flavours, and a lossless BevFlowGrid round trip."""

from __future__ import annotations

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message

from selfsup_motion_ros.adapters.bev_motion import (
    arrow_markers, bev_motion_to_flow_grid, flow_grid_to_bev_motion, flow_image, speed_and_moving_grids,
)
from selfsup_motion_ros.adapters.msg_types import rclpy_message_types, rosbags_message_types
from selfsup_motion_ros.core.bev import GridConfig
from selfsup_motion_ros.core.bev_motion import BevMotion
from selfsup_motion_ros.data.bag import project_typestore

GRID = GridConfig(x_range=(-2.0, 2.0), y_range=(-1.0, 1.0), z_range=(-1.0, 1.0), cell_size=0.5)  # 4 rows x 8 cols


def _motion() -> BevMotion:
    rng = np.random.default_rng(3)
    disp = rng.normal(size=(3, 4, 8, 2)).astype(np.float32)
    valid = rng.random((4, 8)) > 0.3
    return BevMotion(stamp_ns=1_700_000_000_123_456_789, frame_id="base_link", grid=GRID, horizons_s=(0.5, 1.0, -0.5),
                     displacement=disp, valid=valid, checkpoint_id="motionnet-v000003")


@pytest.fixture(params=["rclpy", "rosbags"])
def types(request):
    if request.param == "rclpy":
        return rclpy_message_types()
    return rosbags_message_types(project_typestore())


def _through_the_wire(msg, types):
    """Serialise with the flavour's own CDR code and read back, so a malformed message fails here."""
    if types.flavour == "rclpy":
        return deserialize_message(serialize_message(msg), type(msg))
    store = project_typestore()
    return store.deserialize_cdr(store.serialize_cdr(msg, msg.__msgtype__), msg.__msgtype__)


def test_flow_grid_round_trip_is_lossless(types):
    motion = _motion()
    back = flow_grid_to_bev_motion(_through_the_wire(bev_motion_to_flow_grid(motion, types), types))
    assert back.stamp_ns == motion.stamp_ns and back.frame_id == "base_link"
    # The message carries the x/y layout of the grid (its height crop is the model's business).
    assert (back.grid.x_range, back.grid.y_range, back.grid.cell_size) == (GRID.x_range, GRID.y_range, 0.5)
    assert back.horizons_s == (0.5, 1.0, -0.5)
    np.testing.assert_array_equal(back.displacement, motion.displacement)
    np.testing.assert_array_equal(back.valid, motion.valid)
    assert back.checkpoint_id == "motionnet-v000003"


def test_views_are_valid_messages(types):
    motion = _motion()
    speed, moving = speed_and_moving_grids(motion, types, horizon_s=1.0, max_speed_mps=10.0, min_speed_mps=0.5)
    speed, moving = _through_the_wire(speed, types), _through_the_wire(moving, types)
    data = np.asarray(speed.data, dtype=np.int8).reshape(4, 8)
    assert (data[~motion.valid] == -1).all() and ((data[motion.valid] >= 0) & (data[motion.valid] <= 100)).all()
    assert (speed.info.width, speed.info.height, speed.info.origin.position.x) == (8, 4, -2.0)
    assert set(np.asarray(moving.data, dtype=np.int8).tolist()) <= {-1, 0, 100}

    arrows = _through_the_wire(arrow_markers(motion, types, horizon_s=1.0, min_speed_mps=0.5, stride=2), types)
    assert arrows.markers[0].action == 3  # DELETEALL first
    lines = arrows.markers[1]
    assert lines.type == 5 and len(lines.points) % 2 == 0 and len(lines.colors) == len(lines.points)
    assert len(lines.points) > 0

    image = _through_the_wire(flow_image(motion, types, horizon_s=1.0, max_speed_mps=10.0), types)
    assert (image.height, image.width, image.encoding) == (4, 8, "rgb8")


def test_malformed_flow_grid_is_rejected():
    msg = bev_motion_to_flow_grid(_motion(), rclpy_message_types())
    msg.displacement = msg.displacement[:-2]
    with pytest.raises(ValueError, match="displacement has 190 values, expected 192"):
        flow_grid_to_bev_motion(msg)
