"""Sensor data as the core sees it, whatever the transport (bag file or live topics).

Stamps are integer nanoseconds since the epoch (ROS time); points are metres in the named frame.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from selfsup_motion_ros.core.reduction import shrink_image

NS_PER_S = 1_000_000_000  # stamps are integer nanoseconds


def horizon_index(horizons_s, horizon_s: float) -> int | None:
    """Index of ``horizon_s`` [s] in ``horizons_s`` within 1 us, or None: horizons are floats from configs and
    messages, never compared with ==."""
    for i, h in enumerate(horizons_s):
        if abs(float(h) - float(horizon_s)) < 1e-6:
            return i
    return None


@dataclass
class Sweep:
    """One LiDAR sweep.

    Attributes:
        stamp_ns: acquisition stamp of the sweep.
        frame_id: frame the points are expressed in (the LiDAR frame, e.g. ``lidar_top``).
        points: (N, 4) float32 x, y, z (m), intensity.
        ring: optional (N,) beam index of each point.
    """

    stamp_ns: int
    frame_id: str
    points: np.ndarray
    ring: np.ndarray | None = None


@dataclass(frozen=True)
class CameraCalibration:
    """Intrinsics of one camera, as carried by sensor_msgs/CameraInfo.

    Attributes:
        camera: camera name (e.g. ``cam_front``).
        frame_id: optical frame of the camera.
        width, height: image size in pixels.
        K: (3, 3) intrinsic matrix; D: distortion coefficients; distortion_model: e.g. ``plumb_bob``.
        P: (3, 4) projection matrix of the rectified image.
    """

    camera: str
    frame_id: str
    width: int
    height: int
    K: np.ndarray
    D: np.ndarray = field(default_factory=lambda: np.zeros(0))
    distortion_model: str = ""
    P: np.ndarray | None = None


def check_size_matches_calibration(width: int, height: int, calibration: CameraCalibration) -> None:
    """Raise ValueError if an image's width x height [px] differs from the CameraInfo's."""
    if (width, height) != (calibration.width, calibration.height):
        raise ValueError(f"image of camera {calibration.camera!r} is {width}x{height} but its CameraInfo says "
                         f"{calibration.width}x{calibration.height}")


class CameraFrame:
    """One camera image, given as pixels or as a ``decode`` function that makes them on first use.

    A labeler buffers every frame but pairs only the few nearest its windows' sweeps: six 1920 x 1080 JPEG
    cameras at 12 Hz cost 0.5-0.7 s of CPU per second to decode, of which a window stride of 0.5 s uses about a
    sixth; a labeler that works on smaller images (``core.reduction``) asks for them with ``pixels(reduction)``,
    which a JPEG decodes directly in less than half the time at half size.

    Attributes:
        stamp_ns: exposure stamp.
        camera: camera name; frame_id: its optical frame.
        image: (H, W, 3) uint8 RGB, or (H, W) for mono cameras (decoded on first access; a frame that does not
            decode raises ValueError there, every time): ``pixels(1)``.
        size: (width, height) [px] of the full image when known without decoding (given pixels, an image header).
    """

    __slots__ = ("stamp_ns", "camera", "frame_id", "_source", "_decode", "_made", "_size")

    def __init__(self, stamp_ns: int, camera: str, frame_id: str, image: np.ndarray | None = None, *,
                 decode: Callable[[int], np.ndarray] | None = None, size: tuple[int, int] | None = None) -> None:
        """``decode(reduction)`` returns the pixels shrunk by that factor of ``core.reduction.REDUCTIONS``; the
        frame keeps it (and what it holds, e.g. the compressed message) to decode at another reduction."""
        if (image is None) == (decode is None):
            raise ValueError(f"camera {camera} frame at {stamp_ns} ns: give its image or a decode function, "
                             f"exactly one")
        self.stamp_ns, self.camera, self.frame_id = stamp_ns, camera, frame_id
        self._source, self._decode = image, decode
        self._made = (1, image) if image is not None else None  # (reduction, pixels), one tuple: threads share it
        self._size = (image.shape[1], image.shape[0]) if image is not None else size

    @property
    def image(self) -> np.ndarray:
        return self.pixels(1)

    @property
    def size(self) -> tuple[int, int] | None:
        return self._size

    def pixels(self, reduction: int = 1) -> np.ndarray:
        """The image shrunk by ``reduction`` (1, 2, 4 or 8): (ceil(H / r), ceil(W / r)[, 3]), made once for the
        last reduction asked (a labeler asks for one)."""
        made = self._made
        if made is not None and made[0] == reduction:
            return made[1]
        pixels = self._decode(reduction) if self._decode is not None else shrink_image(self._source, reduction)
        self._made = (reduction, pixels)
        return pixels

    @property
    def decoded(self) -> bool:
        """Whether the pixels exist yet (no decoding happens to answer)."""
        return self._made is not None

    def __repr__(self) -> str:
        pixels = f"image {self._made[1].shape}" if self._made is not None else "not decoded"
        return f"CameraFrame(stamp_ns={self.stamp_ns}, camera={self.camera!r}, frame_id={self.frame_id!r}, {pixels})"


@dataclass
class TrackedBox:
    """One ground-truth 3D box with a persistent identity.

    Attributes:
        instance_id: persistent id across the scene (nuScenes instance token or simulator id).
        category: nuScenes-style category, e.g. ``vehicle.car``.
        T_frame_box: (4, 4) pose of the box centre in the enclosing ``BoxSet.frame_id`` (box x along its length).
        size: (3,) length, width, height in metres.
        velocity: (3,) linear velocity of the box centre in m/s, in the enclosing frame.
    """

    instance_id: str
    category: str
    T_frame_box: np.ndarray
    size: np.ndarray
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))


@dataclass
class BoxSet:
    """Ground-truth boxes at one stamp (every sweep for simulated data, keyframes for nuScenes), frame ``map``."""

    stamp_ns: int
    frame_id: str
    boxes: list[TrackedBox]
