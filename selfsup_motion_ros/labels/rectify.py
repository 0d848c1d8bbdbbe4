"""Rectified images for the labels' pinhole projection: a camera whose CameraInfo carries lens distortion (D) is
undistorted before optical flow, with remap tables made once per calibration. Without this, a point projected with
K alone lands up to tens of pixels from where a distorting lens recorded it, and its flow residual reads as motion.

Models: ``plumb_bob`` and ``rational_polynomial`` (OpenCV's standard model), ``equidistant`` / ``fisheye`` (OpenCV's
fisheye model). The rectified image keeps K (the pinhole of ``CameraInfo.K``), so nothing downstream changes.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np

from selfsup_motion_ros.core.checks import InputError
from selfsup_motion_ros.core.types import CameraCalibration

PINHOLE_MODELS = ("plumb_bob", "rational_polynomial")
FISHEYE_MODELS = ("equidistant", "fisheye")


def is_distorted(calibration: CameraCalibration) -> bool:
    """Whether the calibration's images carry lens distortion (a non-zero D)."""
    return bool(np.any(np.asarray(calibration.D, np.float64) != 0))


def rectify_maps(calibration: CameraCalibration) -> tuple[np.ndarray, np.ndarray]:
    """``cv2.remap`` tables (H, W) float32 that turn the camera's images into pinhole images of K.

    Raises:
        InputError: a non-zero D of a distortion model that is not supported (the message names it).
    """
    K = np.asarray(calibration.K, np.float64)
    D = np.asarray(calibration.D, np.float64).reshape(-1)
    size = (calibration.width, calibration.height)
    model = calibration.distortion_model or "plumb_bob"
    if model in PINHOLE_MODELS:
        return cv2.initUndistortRectifyMap(K, D, None, K, size, cv2.CV_32FC1)
    if model in FISHEYE_MODELS:
        if len(D) < 4:
            raise InputError(f"camera {calibration.camera}: the {model} model takes 4 coefficients, got D {D.tolist()}")
        return cv2.fisheye.initUndistortRectifyMap(K, D[:4], np.eye(3), K, size, cv2.CV_32FC1)
    raise InputError(f"camera {calibration.camera}: distortion model {model!r} with D {D.tolist()} cannot be undone "
                     f"(supported: {', '.join(PINHOLE_MODELS + FISHEYE_MODELS)}); rectify its images upstream")


class Rectifier:
    """Undistorts each camera's images with tables made once per calibration (a new CameraInfo makes new ones)."""

    def __init__(self) -> None:
        self._maps: dict[str, tuple[CameraCalibration, tuple[np.ndarray, np.ndarray]]] = {}

    def rectify(self, calibration: CameraCalibration, image: np.ndarray) -> np.ndarray:
        """(H, W, 3) or (H, W) image -> the same size as a pinhole image of K (as is when D is zero)."""
        if not is_distorted(calibration):
            return image
        cached = self._maps.get(calibration.camera)
        if cached is None or cached[0] is not calibration:
            cached = (calibration, rectify_maps(calibration))
            self._maps[calibration.camera] = cached
        map_x, map_y = cached[1]
        return cv2.remap(image, map_x, map_y, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)

    @staticmethod
    def rectified(calibration: CameraCalibration) -> CameraCalibration:
        """The calibration of the rectified images: the same K, no distortion."""
        if not is_distorted(calibration):
            return calibration
        return dataclasses.replace(calibration, D=np.zeros_like(np.asarray(calibration.D, np.float64)))
