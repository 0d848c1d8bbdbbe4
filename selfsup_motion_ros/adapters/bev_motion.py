"""Predicted BEV motion -> the predictor's messages: BevFlowGrid, speed / moving OccupancyGrids, MarkerArray arrows and
a colour-coded flow Image; and BevFlowGrid -> core ``BevMotion`` for consumers and tests."""

from __future__ import annotations

from typing import Any

import numpy as np

from selfsup_motion_ros.adapters.msg_types import MessageTypes, stamp_to_ns, uint8_view
from selfsup_motion_ros.adapters.transforms import se3_to_pose
from selfsup_motion_ros.core.bev import GridConfig
from selfsup_motion_ros.core.geometry import se3
from selfsup_motion_ros.core.bev_motion import BevMotion, flow_to_rgb, moving_arrows, moving_grid, speed_grid
from selfsup_motion_ros.core.types import NS_PER_S


def _map_info(grid: GridConfig, stamp_ns: int, types: MessageTypes) -> Any:
    from selfsup_motion_ros.adapters.msg_types import ns_to_stamp

    origin = se3_to_pose(se3(translation=[grid.x_range[0], grid.y_range[0], 0.0]), types=types)
    return types.new(types.MapMetaData, map_load_time=ns_to_stamp(stamp_ns, types), resolution=float(grid.cell_size),
                     width=grid.width, height=grid.height, origin=origin)


def bev_motion_to_flow_grid(motion: BevMotion, types: MessageTypes) -> Any:
    """selfsup_motion_msgs/BevFlowGrid of a prediction (layout in the .msg file: [horizon][row][col][xy])."""
    return types.new(
        types.BevFlowGrid,
        header=types.header(stamp_ns=motion.stamp_ns, frame_id=motion.frame_id),
        info=_map_info(motion.grid, motion.stamp_ns, types),
        horizons=types.float32_array(np.asarray(motion.horizons_s, dtype=np.float32)),
        displacement=types.float32_array(np.ascontiguousarray(motion.displacement, dtype=np.float32)),
        valid=types.uint8_array(motion.valid.astype(np.uint8)),
        checkpoint_id=motion.checkpoint_id,
    )


def flow_grid_to_bev_motion(msg: Any) -> BevMotion:
    """Core ``BevMotion`` of a BevFlowGrid message (rclpy or rosbags); sizes are checked against the map info."""
    info = msg.info
    width, height, res = int(info.width), int(info.height), float(info.resolution)
    x0, y0 = float(info.origin.position.x), float(info.origin.position.y)
    grid = GridConfig(x_range=(x0, x0 + width * res), y_range=(y0, y0 + height * res), cell_size=res)
    horizons = tuple(float(h) for h in np.asarray(msg.horizons, dtype=np.float32))
    disp = np.asarray(msg.displacement, dtype=np.float32)
    expected = len(horizons) * height * width * 2
    if disp.size != expected:
        raise ValueError(f"BevFlowGrid displacement has {disp.size} values, expected {expected} "
                         f"({len(horizons)} horizons x {height} x {width} x 2)")
    valid = uint8_view(msg.valid)
    if valid.size != height * width:
        raise ValueError(f"BevFlowGrid valid has {valid.size} cells, expected {height * width}")
    return BevMotion(stamp_ns=stamp_to_ns(msg.header.stamp), frame_id=msg.header.frame_id, grid=grid,
                     horizons_s=horizons, displacement=disp.reshape(len(horizons), height, width, 2),
                     valid=valid.reshape(height, width).astype(bool), checkpoint_id=msg.checkpoint_id)


def occupancy_grid(values: np.ndarray, motion: BevMotion, types: MessageTypes) -> Any:
    """nav_msgs/OccupancyGrid of (H, W) int8 values (-1 unknown, 0..100) on the prediction's grid."""
    return types.new(types.OccupancyGrid, header=types.header(stamp_ns=motion.stamp_ns, frame_id=motion.frame_id),
                     info=_map_info(motion.grid, motion.stamp_ns, types),
                     data=types.int8_array(np.ascontiguousarray(values, dtype=np.int8)))


def speed_and_moving_grids(motion: BevMotion, types: MessageTypes, *, horizon_s: float, max_speed_mps: float,
                           min_speed_mps: float) -> tuple[Any, Any]:
    """The speed OccupancyGrid (0..100 over [0, max_speed_mps]) and the moving-mask OccupancyGrid (100 = moving)."""
    speed = speed_grid(motion, horizon_s=horizon_s, max_speed_mps=max_speed_mps)
    moving = moving_grid(motion, horizon_s=horizon_s, min_speed_mps=min_speed_mps)
    return occupancy_grid(speed, motion, types), occupancy_grid(moving, motion, types)


def arrow_markers(motion: BevMotion, types: MessageTypes, *, horizon_s: float, min_speed_mps: float,
                  stride: int, lifetime_s: float = 0.5, max_arrows: int = 400) -> Any:
    """visualization_msgs/MarkerArray: a DELETEALL, then one LINE_LIST holding a segment per moving block (from the
    cell centre to where it will be after ``horizon_s``), coloured green (slow) to red (fast); the ``max_arrows``
    fastest blocks when there are more.

    One LINE_LIST rather than an ARROW marker per block: thousands of markers cost the predictor ~0.3 s per sweep to
    build and serialise, one list a few milliseconds.
    """
    from selfsup_motion_ros.adapters.msg_types import ns_to_stamp

    header = types.header(stamp_ns=motion.stamp_ns, frame_id=motion.frame_id)
    starts, ends = moving_arrows(motion, horizon_s=horizon_s, min_speed_mps=min_speed_mps, stride=stride)
    speed = np.linalg.norm(ends - starts, axis=1) / abs(horizon_s)
    fastest = np.argsort(-speed, kind="stable")[:max_arrows]
    starts, ends, hot = starts[fastest], ends[fastest], np.minimum(speed[fastest] / 15.0, 1.0)
    points, colors = [], []
    for start, end, h in zip(starts, ends, hot):
        colour = types.new(types.ColorRGBA, r=float(h), g=float(1.0 - h), b=0.2, a=1.0)
        points += [types.new(types.Point, x=float(start[0]), y=float(start[1]), z=0.5),
                   types.new(types.Point, x=float(end[0]), y=float(end[1]), z=0.5)]
        colors += [colour, colour]
    zero_pose = se3_to_pose(np.eye(4), types=types)

    def marker(marker_id: int, kind: int, action: int) -> Any:
        return types.new(
            types.Marker, header=header, ns="bev_motion", id=marker_id, type=kind, action=action, pose=zero_pose,
            scale=types.new(types.Vector3, x=0.08, y=0.0, z=0.0),
            color=types.new(types.ColorRGBA, r=1.0, g=1.0, b=1.0, a=1.0),
            lifetime=ns_to_stamp(int(lifetime_s * NS_PER_S), types), frame_locked=False,
            points=points if action == 0 else [], colors=colors if action == 0 else [], texture_resource="",
            texture=types.new(types.CompressedImage, header=header, format="", data=types.uint8_array(b"")),
            uv_coordinates=[], text="", mesh_resource="",
            mesh_file=types.new(types.MeshFile, filename="", data=types.uint8_array(b"")),
            mesh_use_embedded_materials=False,
        )

    # 3 = DELETEALL (the previous sweep's segments vanish), 5 = LINE_LIST, 0 = ADD
    return types.new(types.MarkerArray, markers=[marker(0, 0, 3), marker(1, 5, 0)])


def flow_image(motion: BevMotion, types: MessageTypes, *, horizon_s: float, max_speed_mps: float) -> Any:
    """sensor_msgs/Image rgb8 of the colour-coded flow, row 0 at the far +y edge (as the grid is seen from above)."""
    from selfsup_motion_ros.adapters.image import array_to_image

    disp = motion.displacement[motion.horizon_index(horizon_s)]
    rgb = flow_to_rgb(disp, max_norm=max_speed_mps * abs(horizon_s), valid=motion.valid)
    return array_to_image(np.ascontiguousarray(rgb[::-1]), stamp_ns=motion.stamp_ns, frame_id=motion.frame_id,
                          types=types, encoding="rgb8")


def motion_outputs(motion: BevMotion, types: MessageTypes, *, horizon_s: float, max_speed_mps: float,
                   min_speed_mps: float, arrow_stride: int) -> dict[str, Any]:
    """Every output message of one prediction, by topic suffix: ``bev_flow``, ``speed``, ``moving``, ``arrows``
    and ``flow_image`` (see the functions above for each)."""
    speed, moving = speed_and_moving_grids(motion, types, horizon_s=horizon_s, max_speed_mps=max_speed_mps,
                                           min_speed_mps=min_speed_mps)
    return {
        "bev_flow": bev_motion_to_flow_grid(motion, types), "speed": speed, "moving": moving,
        "arrows": arrow_markers(motion, types, horizon_s=horizon_s, min_speed_mps=min_speed_mps, stride=arrow_stride),
        "flow_image": flow_image(motion, types, horizon_s=horizon_s, max_speed_mps=max_speed_mps),
    }
