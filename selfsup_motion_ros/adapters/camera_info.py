"""sensor_msgs/CameraInfo <-> core ``CameraCalibration``."""

from __future__ import annotations

from typing import Any

import numpy as np

from selfsup_motion_ros.adapters.msg_types import MessageTypes
from selfsup_motion_ros.core.types import CameraCalibration


def camera_info_to_calibration(msg: Any, *, camera: str | None = None) -> CameraCalibration:
    """Calibration of a CameraInfo (rclpy or rosbags message).

    Args:
        msg: sensor_msgs/CameraInfo (fields ``k``, ``d``, ``p``, ``width``, ``height``, ``distortion_model``).
        camera: camera name (e.g. ``cam_front``); default the header's frame_id.

    Returns:
        CameraCalibration with K (3, 3), D (n,), P (3, 4) float64, or P None when the message's P is all zero
        (unset by the driver).

    Raises:
        ValueError: if K, D or P hold NaN or inf, K is all zero (an uncalibrated camera) or its focal lengths are
            not positive, or the image size is not positive.
    """
    frame_id = msg.header.frame_id
    K = np.asarray(msg.k, dtype=np.float64).reshape(3, 3)
    for name, values in (("K", K), ("D", msg.d), ("P", msg.p)):
        if not np.isfinite(np.asarray(values, dtype=np.float64)).all():
            raise ValueError(f"CameraInfo of frame {frame_id!r} has non-finite values in {name}: "
                             f"{np.asarray(values, dtype=np.float64).reshape(-1).tolist()}")
    if not K.any():
        raise ValueError(f"CameraInfo of frame {frame_id!r} has an all-zero K (camera not calibrated)")
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        raise ValueError(f"CameraInfo of frame {frame_id!r} has focal lengths fx {K[0, 0]}, fy {K[1, 1]}; both "
                         f"must be > 0")
    width, height = int(msg.width), int(msg.height)
    if width <= 0 or height <= 0:
        raise ValueError(f"CameraInfo of frame {frame_id!r} has image size {width}x{height}")
    P = np.asarray(msg.p, dtype=np.float64).reshape(3, 4)
    return CameraCalibration(camera=camera or frame_id, frame_id=frame_id, width=width, height=height, K=K,
                             D=np.asarray(msg.d, dtype=np.float64).reshape(-1),
                             distortion_model=str(msg.distortion_model), P=P if P.any() else None)


def calibration_to_camera_info(calibration: CameraCalibration, *, stamp_ns: int, types: MessageTypes) -> Any:
    """CameraInfo of a calibration: R identity (rectified), P = [K | 0] when the calibration has none, no binning,
    full-image ROI. ``stamp_ns`` is the header stamp in integer nanoseconds."""
    K = np.asarray(calibration.K, dtype=np.float64)
    if K.shape != (3, 3) or not K.any():
        raise ValueError(f"calibration of {calibration.camera!r} needs a non-zero (3, 3) K, got {K.tolist()}")
    P = np.hstack([K, np.zeros((3, 1))]) if calibration.P is None else np.asarray(calibration.P, dtype=np.float64)
    if P.shape != (3, 4):
        raise ValueError(f"calibration of {calibration.camera!r} has P of shape {P.shape}, expected (3, 4)")
    roi = types.new(types.RegionOfInterest, x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    return types.new(
        types.CameraInfo, header=types.header(stamp_ns=stamp_ns, frame_id=calibration.frame_id),
        height=int(calibration.height), width=int(calibration.width), distortion_model=calibration.distortion_model,
        d=types.float64_array(calibration.D), k=K.reshape(-1).copy(), r=np.eye(3).reshape(-1),
        p=P.reshape(-1).copy(), binning_x=0, binning_y=0, roi=roi,
    )
