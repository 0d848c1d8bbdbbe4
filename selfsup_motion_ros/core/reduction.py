"""Camera images at an integer fraction of their size, and the intrinsics that go with them.

The labels' optical flow works at a fraction of the image (``labels.flow.scale``); when a rig's cameras together
have more pixels than the flow can take in time (six 1920 x 1080 cameras), each image is first shrunk by a power of
two, which a JPEG decoder does during decoding in less than half a full decode's time, and the camera is then labelled
as the smaller camera it has become: K scaled with the pixels, so every later stage (projection, thresholds per
focal length, pieces) is unchanged.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # core.types imports this module
    from selfsup_motion_ros.core.types import CameraCalibration

REDUCTIONS = (1, 2, 4, 8)  # JPEG decoders scale by these during decoding


def check_reduction(reduction: int) -> int:
    """``reduction`` if it is one of ``REDUCTIONS``, else ValueError."""
    if reduction not in REDUCTIONS:
        raise ValueError(f"an image reduction must be one of {REDUCTIONS}, got {reduction!r}")
    return reduction


def reduced_size(width: int, height: int, reduction: int) -> tuple[int, int]:
    """(w, h) [px] of a width x height image shrunk by ``reduction``: rounded up, as JPEG decoders do."""
    check_reduction(reduction)
    return -(-width // reduction), -(-height // reduction)


def shrink_image(image: np.ndarray, reduction: int) -> np.ndarray:
    """(H, W[, C]) image -> (ceil(H / r), ceil(W / r)[, C]), each pixel the mean of the r x r block it covers (the
    last row and column of an odd side over the edge repeated), as a JPEG decoder shrinks; as is for r = 1."""
    if check_reduction(reduction) == 1:
        return image
    import cv2  # here: the predictor, which never shrinks an image, does not load OpenCV with core.types

    height, width = image.shape[:2]
    w, h = reduced_size(width, height, reduction)
    if (w * reduction, h * reduction) != (width, height):
        image = cv2.copyMakeBorder(image, 0, h * reduction - height, 0, w * reduction - width, cv2.BORDER_REPLICATE)
    return cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA)


def reduced_calibration(calibration: CameraCalibration, reduction: int) -> CameraCalibration:
    """The intrinsics of ``calibration``'s images shrunk by ``reduction`` (``shrink_image``, a JPEG's scaled
    decoding): pixel (u, v) of the full image lands at ((u + 0.5) / r - 0.5, (v + 0.5) / r - 0.5); K and P are
    scaled so, D is kept (it acts on normalised coordinates)."""
    if check_reduction(reduction) == 1:
        return calibration
    width, height = reduced_size(calibration.width, calibration.height, reduction)
    r = float(reduction)
    to_reduced = np.array([[1 / r, 0.0, 0.5 / r - 0.5], [0.0, 1 / r, 0.5 / r - 0.5], [0.0, 0.0, 1.0]])
    P = None if calibration.P is None else to_reduced @ np.asarray(calibration.P, np.float64)
    return dataclasses.replace(calibration, width=width, height=height,
                               K=to_reduced @ np.asarray(calibration.K, np.float64), P=P)
