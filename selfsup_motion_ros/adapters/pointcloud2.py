"""sensor_msgs/PointCloud2 <-> numpy and core ``Sweep``.

Fields are read by name, offset and datatype, so any point_step and field order works (Velodyne/Ouster/nuScenes
layouts with padding, ring, time, ...). The point buffer is viewed in place through a numpy structured dtype built from
the field offsets (no per-point Python); only the output columns are copied.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from selfsup_motion_ros.adapters.msg_types import MessageTypes, stamp_to_ns, uint8_view
from selfsup_motion_ros.core.types import Sweep

# sensor_msgs/PointField datatype constant -> numpy type code (byte order added per message).
_DATATYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
_FLOAT32 = 7
_UINT16 = 4
_REQUIRED = ("x", "y", "z")
_XYZI = ("x", "y", "z", "intensity")
# Written layout: x y z intensity float32, then (with ring) uint16 ring and 2 bytes so points stay 4-byte aligned.
_POINT_STEP = 16
_POINT_STEP_RING = 20


def _field_dtype(msg: Any, name: str) -> tuple[int, np.dtype]:
    """Offset and numpy dtype of one field of the cloud, validated against point_step."""
    field = next(f for f in msg.fields if f.name == name)
    if field.datatype not in _DATATYPES:
        raise ValueError(f"PointCloud2 field {name!r} has unknown datatype {field.datatype} "
                         f"(expected one of {sorted(_DATATYPES)})")
    if field.count > 1:
        raise ValueError(f"PointCloud2 field {name!r} has count {field.count}; only scalar fields are read")
    dtype = np.dtype(_DATATYPES[field.datatype]).newbyteorder(">" if msg.is_bigendian else "<")
    if field.offset + dtype.itemsize > msg.point_step:
        raise ValueError(f"PointCloud2 field {name!r} at offset {field.offset} ({dtype.itemsize} bytes) does not fit "
                         f"point_step {msg.point_step}")
    return field.offset, dtype


def _structured_view(msg: Any, names: Sequence[str]) -> np.ndarray:
    """(height * width,) structured view of ``names`` into the message buffer (a copy only if rows are padded).

    Raises:
        ValueError: if x, y or z is missing, or the buffer size disagrees with width, height, point_step, row_step.
    """
    available = [f.name for f in msg.fields]
    missing = [n for n in _REQUIRED if n not in available]
    if missing:
        raise ValueError(f"PointCloud2 lacks fields {missing}; available fields: {available}")
    height, width, point_step, row_step = int(msg.height), int(msg.width), int(msg.point_step), int(msg.row_step)
    if row_step < width * point_step:
        raise ValueError(f"PointCloud2 row_step {row_step} is smaller than width * point_step = "
                         f"{width} * {point_step} = {width * point_step}")
    buf = uint8_view(msg.data)
    if len(buf) != height * row_step:
        raise ValueError(f"PointCloud2 data has {len(buf)} bytes, expected height * row_step = {height} * {row_step} "
                         f"= {height * row_step} (width {width}, point_step {point_step})")
    layout = [(n, *_field_dtype(msg, n)) for n in names if n in available]
    dtype = np.dtype({"names": [n for n, _, _ in layout], "formats": [d for _, _, d in layout],
                      "offsets": [o for _, o, _ in layout], "itemsize": point_step})
    view = np.ndarray(shape=(height, width), dtype=dtype, buffer=buf, strides=(row_step, point_step))
    return view.reshape(-1)


def _columns(view: np.ndarray, names: Sequence[str], dtype: type) -> np.ndarray:
    """(N, len(names)) array of the named fields of a structured view; fields it lacks are 0."""
    out = np.zeros((len(view), len(names)), dtype=dtype)
    for j, name in enumerate(names):
        if name in view.dtype.names:
            out[:, j] = view[name]
    return out


def pointcloud2_to_array(msg: Any, *, fields: Sequence[str] = _XYZI) -> np.ndarray:
    """Points of a PointCloud2 (rclpy or rosbags message) as float32 columns.

    Args:
        msg: sensor_msgs/PointCloud2; any point_step, field order, height, row padding and byte order.
        fields: names of the columns to return, in order. x, y and z must exist in the cloud; any other requested
            field the cloud lacks (e.g. ``intensity`` of an xyz-only cloud) is returned as a column of 0.

    Returns:
        (N, len(fields)) float32, e.g. x, y, z [m], intensity; points with a NaN or inf in any column are dropped.

    Raises:
        ValueError: if x/y/z are missing (naming the available fields), the data size disagrees with
            height * row_step, or a read field has an unknown datatype, a count above 1 (count 0 is taken as
            the scalar that sloppy drivers mean by it) or does not fit point_step.
    """
    out = _columns(_structured_view(msg, fields), fields, np.float32)
    finite = np.isfinite(out).all(axis=1)
    return out if finite.all() else out[finite]


def pointcloud2_to_sweep(msg: Any) -> Sweep:
    """Core ``Sweep`` of a PointCloud2: (N, 4) float32 x, y, z [m], intensity (0 if absent), and ``ring`` (N,)
    uint16 when the cloud has a ring field. Points with a non-finite coordinate or intensity are dropped."""
    names = {f.name for f in msg.fields}
    view = _structured_view(msg, (*_XYZI, "ring"))
    points = _columns(view, _XYZI, np.float32)
    finite = np.isfinite(points).all(axis=1)
    ring = None
    if "ring" in names:
        ring_raw = view["ring"][finite]
        if ring_raw.size and (ring_raw.min() < 0 or ring_raw.max() > np.iinfo(np.uint16).max):
            raise ValueError(f"PointCloud2 ring values span [{ring_raw.min()}, {ring_raw.max()}], outside uint16")
        ring = ring_raw.astype(np.uint16)
    return Sweep(stamp_ns=stamp_to_ns(msg.header.stamp), frame_id=msg.header.frame_id,
                 points=points[finite], ring=ring)


def array_to_pointcloud2(points: np.ndarray, *, stamp_ns: int, frame_id: str, types: MessageTypes,
                         ring: np.ndarray | None = None) -> Any:
    """PointCloud2 (height 1, little-endian) of points.

    Args:
        points: (N, 4) x, y, z [m], intensity; written as float32 fields at offsets 0, 4, 8, 12.
        stamp_ns: header stamp in integer nanoseconds; frame_id: header frame.
        types: message classes of the wanted flavour (``rclpy_message_types()`` or ``rosbags_message_types(...)``).
        ring: optional (N,) beam index, written as a uint16 field at offset 16 (point_step 20, else 16).

    Raises:
        ValueError: if points is not (N, 4) or ring's length differs from N or its values do not fit uint16.
    """
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] != 4:
        raise ValueError(f"points must be (N, 4) x, y, z, intensity, got shape {pts.shape}")
    names, formats, offsets = list(_XYZI), ["<f4"] * 4, [0, 4, 8, 12]
    if ring is not None:
        ring = np.asarray(ring)
        if ring.shape != (len(pts),):
            raise ValueError(f"ring must be ({len(pts)},) like points, got shape {ring.shape}")
        if ring.size and (ring.min() < 0 or ring.max() > np.iinfo(np.uint16).max):
            raise ValueError(f"ring values span [{ring.min()}, {ring.max()}], outside uint16")
        names, formats, offsets = names + ["ring"], formats + ["<u2"], offsets + [16]
    point_step = _POINT_STEP if ring is None else _POINT_STEP_RING
    cloud = np.zeros(len(pts), dtype=np.dtype({"names": names, "formats": formats, "offsets": offsets,
                                               "itemsize": point_step}))
    for j, name in enumerate(_XYZI):
        cloud[name] = pts[:, j]
    if ring is not None:
        cloud["ring"] = ring
    point_fields = [types.new(types.PointField, name=n, offset=o, datatype=_UINT16 if n == "ring" else _FLOAT32,
                              count=1) for n, o in zip(names, offsets)]
    return types.new(
        types.PointCloud2, header=types.header(stamp_ns=stamp_ns, frame_id=frame_id), height=1, width=len(pts),
        fields=point_fields, is_bigendian=False, point_step=point_step, row_step=point_step * len(pts),
        data=types.uint8_array(cloud), is_dense=bool(np.isfinite(pts).all()),
    )
