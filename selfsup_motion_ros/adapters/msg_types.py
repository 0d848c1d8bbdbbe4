"""Message classes of one flavour (rclpy or rosbags) behind one namespace, so adapters can build messages of either.

Reading a message never needs this module: the adapters read fields by name (duck typing), and rclpy messages and
rosbags' deserialised messages have the same field names. Building a message does, because the classes differ:

- rclpy classes take keyword arguments with defaults, and store ``uint8[]`` as ``array.array('B')`` and ``float64[]``
  as ``array.array('d')`` (anything else is validated element by element, which is slow for large buffers);
- rosbags classes are dataclasses whose every field is required (no defaults), with a class-level ``__msgtype__``,
  and they store primitive arrays as numpy arrays (their CDR serialiser needs that).

``MessageTypes.new`` and the ``*_array`` helpers hide those differences.
"""

from __future__ import annotations

import array
import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from selfsup_motion_ros.core.types import NS_PER_S

_INT32_MAX = 2**31 - 1

# MessageTypes attribute -> ROS type name (package/msg/Name).
_TYPE_NAMES = {
    "Time": "builtin_interfaces/msg/Time",
    "Header": "std_msgs/msg/Header",
    "PointField": "sensor_msgs/msg/PointField",
    "PointCloud2": "sensor_msgs/msg/PointCloud2",
    "Image": "sensor_msgs/msg/Image",
    "CompressedImage": "sensor_msgs/msg/CompressedImage",
    "CameraInfo": "sensor_msgs/msg/CameraInfo",
    "RegionOfInterest": "sensor_msgs/msg/RegionOfInterest",
    "Vector3": "geometry_msgs/msg/Vector3",
    "Quaternion": "geometry_msgs/msg/Quaternion",
    "Point": "geometry_msgs/msg/Point",
    "Pose": "geometry_msgs/msg/Pose",
    "Transform": "geometry_msgs/msg/Transform",
    "TransformStamped": "geometry_msgs/msg/TransformStamped",
    "TFMessage": "tf2_msgs/msg/TFMessage",
}

# Output and project message types: present for rclpy (the colcon workspace provides the project's), and for rosbags
# when the typestore has them (``data.bag`` registers the project's); None otherwise.
_OPTIONAL_TYPE_NAMES = {
    "ColorRGBA": "std_msgs/msg/ColorRGBA",
    "MapMetaData": "nav_msgs/msg/MapMetaData",
    "OccupancyGrid": "nav_msgs/msg/OccupancyGrid",
    "MeshFile": "visualization_msgs/msg/MeshFile",
    "Marker": "visualization_msgs/msg/Marker",
    "MarkerArray": "visualization_msgs/msg/MarkerArray",
    "KeyValue": "diagnostic_msgs/msg/KeyValue",
    "DiagnosticStatus": "diagnostic_msgs/msg/DiagnosticStatus",
    "DiagnosticArray": "diagnostic_msgs/msg/DiagnosticArray",
    "BevFlowGrid": "selfsup_motion_msgs/msg/BevFlowGrid",
}


@dataclass(frozen=True)
class MessageTypes:
    """Message classes of one flavour; build instances with ``new`` rather than calling the classes.

    Attributes:
        flavour: ``"rclpy"`` or ``"rosbags"``.
        Time ... TFMessage: the message classes named like their ROS types.
    """

    flavour: str
    Time: type
    Header: type
    PointField: type
    PointCloud2: type
    Image: type
    CompressedImage: type
    CameraInfo: type
    RegionOfInterest: type
    Vector3: type
    Quaternion: type
    Point: type
    Pose: type
    Transform: type
    TransformStamped: type
    TFMessage: type
    ColorRGBA: type | None = None
    MapMetaData: type | None = None
    OccupancyGrid: type | None = None
    MeshFile: type | None = None
    Marker: type | None = None
    MarkerArray: type | None = None
    KeyValue: type | None = None
    DiagnosticStatus: type | None = None
    DiagnosticArray: type | None = None
    BevFlowGrid: type | None = None

    def __post_init__(self) -> None:
        if self.flavour not in ("rclpy", "rosbags"):
            raise ValueError(f"message flavour must be 'rclpy' or 'rosbags', got {self.flavour!r}")

    def new(self, cls: type, **fields: Any) -> Any:
        """An instance of ``cls`` from keyword fields.

        For rosbags every field must be given (its dataclasses have no defaults); a missing one raises ValueError
        naming it, instead of a TypeError from deep inside the dataclass constructor.
        """
        if self.flavour == "rosbags":
            required = [f.name for f in dataclasses.fields(cls)
                        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
            missing = [name for name in required if name not in fields]
            if missing:
                raise ValueError(f"{cls.__msgtype__}: missing fields {missing} (given {sorted(fields)})")
        return cls(**fields)

    def uint8_array(self, data: bytes | bytearray | memoryview | np.ndarray) -> Any:
        """A ``uint8[]`` field value holding ``data`` (one copy for rclpy, none for a contiguous numpy array)."""
        if self.flavour == "rosbags":
            if isinstance(data, np.ndarray):
                return np.ascontiguousarray(data).reshape(-1).view(np.uint8)
            return np.frombuffer(data, dtype=np.uint8)
        out = array.array("B")
        out.frombytes(memoryview(np.ascontiguousarray(data)).cast("B") if isinstance(data, np.ndarray) else data)
        return out

    def float64_array(self, values: np.ndarray | list[float]) -> Any:
        """A variable-length ``float64[]`` field value (e.g. CameraInfo.d)."""
        vals = np.ascontiguousarray(values, dtype=np.float64).reshape(-1)
        return vals.copy() if self.flavour == "rosbags" else array.array("d", vals.tobytes())

    def float32_array(self, values: np.ndarray | list[float]) -> Any:
        """A variable-length ``float32[]`` field value (e.g. BevFlowGrid.displacement), flattened."""
        vals = np.ascontiguousarray(values, dtype=np.float32).reshape(-1)
        return vals.copy() if self.flavour == "rosbags" else array.array("f", vals.tobytes())

    def int8_array(self, values: np.ndarray | list[int]) -> Any:
        """A variable-length ``int8[]`` field value (e.g. OccupancyGrid.data), flattened."""
        vals = np.ascontiguousarray(values, dtype=np.int8).reshape(-1)
        return vals.copy() if self.flavour == "rosbags" else array.array("b", vals.tobytes())

    def header(self, *, stamp_ns: int, frame_id: str) -> Any:
        """A std_msgs/Header with the stamp in integer nanoseconds."""
        return self.new(self.Header, stamp=ns_to_stamp(stamp_ns, self), frame_id=frame_id)


def rclpy_message_types() -> MessageTypes:
    """The rclpy message classes (sensor_msgs, geometry_msgs, std_msgs, builtin_interfaces, tf2_msgs).

    Imported here, not at module level, so that the adapters stay importable without a ROS installation.
    tf2_msgs comes from the colcon workspace (ros_ws) when the environment has none of its own.
    """
    import importlib

    classes = {}
    for attr, type_name in {**_TYPE_NAMES, **_OPTIONAL_TYPE_NAMES}.items():
        package, _, name = type_name.split("/")
        classes[attr] = getattr(importlib.import_module(f"{package}.msg"), name)
    return MessageTypes(flavour="rclpy", **classes)


def rosbags_message_types(typestore: Any) -> MessageTypes:
    """The message classes of a rosbags typestore, e.g. ``get_typestore(Stores.ROS2_JAZZY)``.

    Raises:
        ValueError: if the typestore lacks one of the types (naming the missing ones).
    """
    missing = [name for name in _TYPE_NAMES.values() if name not in typestore.types]
    if missing:
        raise ValueError(f"typestore lacks message types {missing}")
    classes = {attr: typestore.types[name] for attr, name in _TYPE_NAMES.items()}
    classes.update({attr: typestore.types.get(name) for attr, name in _OPTIONAL_TYPE_NAMES.items()})
    return MessageTypes(flavour="rosbags", **classes)


def uint8_view(data: Any) -> np.ndarray:
    """A message's ``uint8[]`` field (array.array, numpy array, bytes or list) as a 1-D uint8 array, without a copy
    unless it is a list."""
    if isinstance(data, np.ndarray):
        return np.ascontiguousarray(data).reshape(-1).view(np.uint8)
    try:
        return np.frombuffer(data, dtype=np.uint8)
    except TypeError:
        return np.asarray(data, dtype=np.uint8)


def stamp_to_ns(stamp: Any) -> int:
    """Integer nanoseconds of a builtin_interfaces/Time (fields ``sec``, ``nanosec``)."""
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def ns_to_stamp(ns: int, types: MessageTypes) -> Any:
    """builtin_interfaces/Time of integer nanoseconds.

    Raises:
        ValueError: if ``ns`` is negative or its seconds do not fit the message's int32 ``sec``.
    """
    ns = int(ns)
    sec, nanosec = divmod(ns, NS_PER_S)
    if ns < 0 or sec > _INT32_MAX:
        raise ValueError(f"stamp {ns} ns is outside builtin_interfaces/Time's range [0, {_INT32_MAX}] s")
    return types.new(types.Time, sec=sec, nanosec=nanosec)
