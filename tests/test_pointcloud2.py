"""PointCloud2 <-> numpy on rclpy and rosbags messages: layouts, byte order, padding, bad input, round trips."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from selfsup_motion_ros.adapters.msg_types import rclpy_message_types, rosbags_message_types
from selfsup_motion_ros.adapters.pointcloud2 import (
    array_to_pointcloud2,
    pointcloud2_to_array,
    pointcloud2_to_sweep,
)

INT8, UINT8, INT16, UINT16, INT32, UINT32, FLOAT32, FLOAT64 = range(1, 9)
STRUCT_CODES = {INT8: "b", UINT8: "B", INT16: "h", UINT16: "H", INT32: "i", UINT32: "I", FLOAT32: "f", FLOAT64: "d"}
NAN = float("nan")


def make_cloud(types, layout, rows, *, point_step, height=1, row_pad=0, bigendian=False, stamp_ns=5_000_000_123):
    """A PointCloud2 built point by point with struct (independent of the code under test).

    layout: [(name, offset, datatype)]; rows: list of per-point value tuples in layout order, height * width of them.
    """
    width = len(rows) // height
    order = ">" if bigendian else "<"
    row_step = width * point_step + row_pad
    data = bytearray(height * row_step)
    for k, values in enumerate(rows):
        base = (k // width) * row_step + (k % width) * point_step
        for (_, offset, datatype), value in zip(layout, values):
            struct.pack_into(order + STRUCT_CODES[datatype], data, base + offset, value)
    fields = [types.new(types.PointField, name=n, offset=o, datatype=d, count=1) for n, o, d in layout]
    return types.new(types.PointCloud2, header=types.header(stamp_ns=stamp_ns, frame_id="lidar_top"), height=height,
                     width=width, fields=fields, is_bigendian=bigendian, point_step=point_step, row_step=row_step,
                     data=types.uint8_array(bytes(data)), is_dense=False)


XYZI16 = [("x", 0, FLOAT32), ("y", 4, FLOAT32), ("z", 8, FLOAT32), ("intensity", 12, FLOAT32)]
ROWS16 = [(1.0, 2.0, 3.0, 10.0), (-4.5, 0.25, -1.0, 0.0), (NAN, 1.0, 1.0, 5.0), (7.0, 8.0, 9.0, 255.0)]


def test_point_step_16_drops_nan_points(types):
    msg = make_cloud(types, XYZI16, ROWS16, point_step=16)
    out = pointcloud2_to_array(msg)
    assert out.dtype == np.float32
    np.testing.assert_array_equal(out, [[1, 2, 3, 10], [-4.5, 0.25, -1, 0], [7, 8, 9, 255]])


def test_point_step_20_with_ring_to_sweep(types):
    layout = XYZI16 + [("ring", 16, UINT16)]
    rows = [(1.0, 0.0, 0.5, 3.0, 31), (float("inf"), 0.0, 0.0, 1.0, 7), (0.0, -2.0, 0.0, 4.0, 0)]
    sweep = pointcloud2_to_sweep(make_cloud(types, layout, rows, point_step=20))
    assert sweep.stamp_ns == 5_000_000_123
    assert sweep.frame_id == "lidar_top"
    np.testing.assert_array_equal(sweep.points, [[1, 0, 0.5, 3], [0, -2, 0, 4]])
    assert sweep.ring.dtype == np.uint16
    np.testing.assert_array_equal(sweep.ring, [31, 0])


def test_point_step_32_big_endian_padded_rows_height_2(types):
    # Shuffled order, mixed datatypes, 4 bytes of padding per point and 8 per row, big-endian.
    layout = [("intensity", 0, UINT8), ("ring", 2, UINT16), ("x", 8, FLOAT64), ("y", 16, FLOAT64),
              ("z", 24, FLOAT32)]
    rows = [(200, 1, 1.5, -2.5, 0.125), (3, 2, 10.0, 20.0, 30.0), (0, 3, -1.0, -1.0, -1.0), (255, 4, 0.0, 0.0, 2.0)]
    msg = make_cloud(types, layout, rows, point_step=32, height=2, row_pad=8, bigendian=True)
    out = pointcloud2_to_array(msg)
    np.testing.assert_array_equal(out, [[1.5, -2.5, 0.125, 200], [10, 20, 30, 3], [-1, -1, -1, 0], [0, 0, 2, 255]])
    np.testing.assert_array_equal(pointcloud2_to_sweep(msg).ring, [1, 2, 3, 4])


def test_every_datatype_read_by_name(types):
    layout = [("x", 0, FLOAT32), ("y", 4, FLOAT32), ("z", 8, FLOAT32), ("a", 12, INT8), ("b", 13, UINT8),
              ("c", 14, INT16), ("d", 16, UINT16), ("e", 20, INT32), ("f", 24, UINT32), ("g", 28, FLOAT64)]
    rows = [(0.0, 0.0, 0.0, -7, 250, -30000, 60000, -2_000_000, 4_000_000, 0.5)]
    msg = make_cloud(types, layout, rows, point_step=36)
    out = pointcloud2_to_array(msg, fields=("g", "f", "e", "d", "c", "b", "a"))
    np.testing.assert_array_equal(out, [[0.5, 4_000_000, -2_000_000, 60000, -30000, 250, -7]])


def test_missing_intensity_is_zero(types):
    msg = make_cloud(types, XYZI16[:3], [(1.0, 2.0, 3.0), (4.0, 5.0, 6.0)], point_step=12)
    np.testing.assert_array_equal(pointcloud2_to_array(msg), [[1, 2, 3, 0], [4, 5, 6, 0]])
    assert pointcloud2_to_sweep(msg).ring is None


def test_missing_xyz_names_available_fields(types):
    layout = [("x", 0, FLOAT32), ("y", 4, FLOAT32), ("intensity", 8, FLOAT32)]
    msg = make_cloud(types, layout, [(1.0, 2.0, 3.0)], point_step=12)
    with pytest.raises(ValueError, match=r"lacks fields \['z'\].*\['x', 'y', 'intensity'\]"):
        pointcloud2_to_array(msg)


def test_data_size_mismatch_names_both_sizes(types):
    msg = make_cloud(types, XYZI16, ROWS16, point_step=16)
    msg.width = 5
    msg.row_step = 80
    with pytest.raises(ValueError, match=r"64 bytes, expected .* = 80"):
        pointcloud2_to_array(msg)


def test_row_step_smaller_than_row(types):
    msg = make_cloud(types, XYZI16, ROWS16, point_step=16)
    msg.row_step = 60
    with pytest.raises(ValueError, match="row_step 60"):
        pointcloud2_to_array(msg)


def test_bad_datatype_and_field_past_point_step(types):
    msg = make_cloud(types, XYZI16, ROWS16, point_step=16)
    msg.fields[3].datatype = 9
    with pytest.raises(ValueError, match="unknown datatype 9"):
        pointcloud2_to_array(msg)
    msg = make_cloud(types, XYZI16, ROWS16, point_step=16)
    msg.fields[3].offset = 14
    with pytest.raises(ValueError, match="'intensity' at offset 14"):
        pointcloud2_to_array(msg)


@pytest.mark.parametrize("with_ring", [False, True])
def test_round_trip(types, with_ring):
    rng = np.random.default_rng(0)
    points = rng.normal(size=(500, 4)).astype(np.float32)
    ring = rng.integers(0, 32, size=500) if with_ring else None
    msg = array_to_pointcloud2(points, stamp_ns=1_700_000_000_250_000_000, frame_id="lidar_top", types=types,
                               ring=ring)
    assert msg.point_step == (20 if with_ring else 16)
    assert msg.row_step == msg.point_step * 500 and msg.is_dense
    sweep = pointcloud2_to_sweep(msg)
    assert sweep.stamp_ns == 1_700_000_000_250_000_000
    np.testing.assert_array_equal(sweep.points, points)
    np.testing.assert_array_equal(pointcloud2_to_array(msg), points)
    if with_ring:
        np.testing.assert_array_equal(sweep.ring, ring)


def test_rosbags_cdr_round_trip_and_rclpy_bytes(jazzy_typestore):
    """Deserialised rosbags messages (numpy data) and rclpy-serialised bytes read the same points."""
    store = jazzy_typestore
    points = np.array([[1, 2, 3, 4], [5, 6, 7, 8]], dtype=np.float32)
    msg = array_to_pointcloud2(points, stamp_ns=42, frame_id="lidar_top", types=rosbags_message_types(store),
                               ring=np.array([0, 1]))
    cdr = store.serialize_cdr(msg, "sensor_msgs/msg/PointCloud2")
    np.testing.assert_array_equal(pointcloud2_to_array(store.deserialize_cdr(cdr, "sensor_msgs/msg/PointCloud2")),
                                  points)
    from rclpy import serialization
    rclpy_msg = array_to_pointcloud2(points, stamp_ns=42, frame_id="lidar_top", types=rclpy_message_types())
    raw = serialization.serialize_message(rclpy_msg)
    np.testing.assert_array_equal(pointcloud2_to_array(store.deserialize_cdr(raw, "sensor_msgs/msg/PointCloud2")),
                                  points)


def test_nan_input_clears_is_dense_and_empty_cloud(types):
    points = np.array([[NAN, 0, 0, 1], [1, 1, 1, 1]], dtype=np.float32)
    msg = array_to_pointcloud2(points, stamp_ns=1, frame_id="lidar_top", types=types)
    assert not msg.is_dense
    np.testing.assert_array_equal(pointcloud2_to_array(msg), [[1, 1, 1, 1]])
    empty = array_to_pointcloud2(np.zeros((0, 4)), stamp_ns=1, frame_id="lidar_top", types=types)
    assert pointcloud2_to_array(empty).shape == (0, 4)


def test_array_to_pointcloud2_bad_input(types):
    with pytest.raises(ValueError, match=r"\(N, 4\).*\(3, 3\)"):
        array_to_pointcloud2(np.zeros((3, 3)), stamp_ns=1, frame_id="l", types=types)
    with pytest.raises(ValueError, match=r"ring must be \(3,\)"):
        array_to_pointcloud2(np.zeros((3, 4)), stamp_ns=1, frame_id="l", types=types, ring=np.zeros(2))
    with pytest.raises(ValueError, match="outside uint16"):
        array_to_pointcloud2(np.zeros((1, 4)), stamp_ns=1, frame_id="l", types=types, ring=np.array([70000]))


def test_field_count(types):
    msg = make_cloud(types, XYZI16, ROWS16, point_step=16)
    msg.fields[3].count = 0  # some drivers leave count 0 for scalars
    assert pointcloud2_to_array(msg).shape == (3, 4)
    msg.fields[3].count = 3
    with pytest.raises(ValueError, match="'intensity' has count 3"):
        pointcloud2_to_array(msg)
