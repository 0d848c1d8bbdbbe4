"""sensor_msgs/Image and CompressedImage <-> numpy RGB, without cv_bridge.

The core's images are (H, W, 3) uint8 RGB; mono cameras stay (H, W) (uint8 for mono8, uint16 for mono16/16UC1).
"""

from __future__ import annotations

import functools
import io
from typing import Any

import cv2
import numpy as np
import PIL.Image

from selfsup_motion_ros.adapters.msg_types import MessageTypes, stamp_to_ns, uint8_view
from selfsup_motion_ros.core.reduction import check_reduction, reduced_calibration, shrink_image
from selfsup_motion_ros.core.types import CameraCalibration, CameraFrame, check_size_matches_calibration

# encoding -> (channels, numpy dtype, channel order to reach RGB or None for mono).
_ENCODINGS = {
    "rgb8": (3, np.uint8, [0, 1, 2]),
    "bgr8": (3, np.uint8, [2, 1, 0]),
    "rgba8": (4, np.uint8, [0, 1, 2]),
    "bgra8": (4, np.uint8, [2, 1, 0]),
    "8UC3": (3, np.uint8, [2, 1, 0]),  # OpenCV's default channel order is BGR
    "mono8": (1, np.uint8, None),
    "8UC1": (1, np.uint8, None),
    "mono16": (1, np.uint16, None),
    "16UC1": (1, np.uint16, None),
}
_JPEG_MAGIC = b"\xff\xd8\xff"
# reduction -> (colour, mono) imdecode flags that shrink a JPEG while decoding it
_REDUCED_JPEG = {2: (cv2.IMREAD_REDUCED_COLOR_2, cv2.IMREAD_REDUCED_GRAYSCALE_2),
                 4: (cv2.IMREAD_REDUCED_COLOR_4, cv2.IMREAD_REDUCED_GRAYSCALE_4),
                 8: (cv2.IMREAD_REDUCED_COLOR_8, cv2.IMREAD_REDUCED_GRAYSCALE_8)}
_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def image_to_array(msg: Any) -> np.ndarray:
    """Pixels of a sensor_msgs/Image (rclpy or rosbags message).

    Args:
        msg: Image with encoding rgb8, bgr8, rgba8, bgra8, 8UC3 (BGR), mono8/8UC1 or mono16/16UC1; rows may be padded
            (``step`` > width * bytes per pixel); 16-bit data honours ``is_bigendian``.

    Returns:
        (H, W, 3) uint8 RGB (alpha dropped) for colour encodings, (H, W) uint8 or uint16 for mono; a copy.

    Raises:
        ValueError: on an unknown encoding, a ``step`` too small for the width, or len(data) != step * height.
    """
    if msg.encoding not in _ENCODINGS:
        raise ValueError(f"unsupported Image encoding {msg.encoding!r} (supported: {sorted(_ENCODINGS)})")
    channels, dtype, order = _ENCODINGS[msg.encoding]
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    row_bytes = width * channels * np.dtype(dtype).itemsize
    if step < row_bytes:
        raise ValueError(f"Image step {step} is smaller than width * bytes per pixel = {row_bytes} ({msg.encoding})")
    buf = uint8_view(msg.data)
    if len(buf) != step * height:
        raise ValueError(f"Image data has {len(buf)} bytes, expected step * height = {step} * {height} = "
                         f"{step * height} ({msg.encoding}, width {width})")
    pixel_dtype = np.dtype(dtype).newbyteorder(">" if msg.is_bigendian else "<")
    rows = buf.reshape(height, step)[:, :row_bytes]
    pixels = np.ascontiguousarray(rows).view(pixel_dtype).reshape(height, width, channels)
    if order is None:
        return pixels[:, :, 0].astype(dtype)
    return np.ascontiguousarray(pixels[:, :, order])


def _decoded_to_rgb(decoded: np.ndarray, fmt: str) -> np.ndarray:
    """RGB (or mono) array of what cv2.imdecode returned (BGR, BGRA or mono)."""
    if decoded.ndim == 2:
        return decoded
    if decoded.dtype != np.uint8:
        raise ValueError(f"CompressedImage ({fmt!r}) decodes to {decoded.dtype} colour, only 8-bit colour is supported")
    code = cv2.COLOR_BGRA2RGB if decoded.shape[2] == 4 else cv2.COLOR_BGR2RGB
    return cv2.cvtColor(decoded, code)


def compressed_image_to_array(msg: Any, reduction: int = 1) -> np.ndarray:
    """Pixels of a sensor_msgs/CompressedImage holding JPEG or PNG.

    Args:
        msg: CompressedImage whose ``format`` names jpeg/jpg or png, plain (``"jpeg"``) or image_transport style
            (``"bgr8; jpeg compressed bgr8"``).
        reduction: shrink by this factor of ``core.reduction.REDUCTIONS``; a JPEG is decoded at that size directly
            (libjpeg's scaled decoding), a PNG decoded in full and shrunk.

    Returns:
        (H, W, 3) uint8 RGB, or (H, W) for a mono image (uint16 for a 16-bit PNG), (ceil(H / r), ceil(W / r)) with
        a reduction r.

    Raises:
        ValueError: on another format (including compressedDepth, whose payload has a private header) or bytes
            that do not decode.
    """
    fmt = str(msg.format)
    lowered = fmt.lower()
    if "compresseddepth" in lowered or not any(k in lowered for k in ("jpeg", "jpg", "png")):
        raise ValueError(f"unsupported CompressedImage format {fmt!r} (supported: jpeg, png)")
    check_reduction(reduction)
    buf = uint8_view(msg.data)
    flag = cv2.IMREAD_UNCHANGED
    if reduction > 1 and bytes(buf[:3]) == _JPEG_MAGIC:
        header = _header(buf)
        # as IMREAD_UNCHANGED: the pixels as stored, whatever an EXIF orientation tag says
        flag = _REDUCED_JPEG[reduction][header is not None and header[1] == "L"] | cv2.IMREAD_IGNORE_ORIENTATION
        reduction = 1  # the decoder shrinks it
    decoded = cv2.imdecode(buf, flag) if len(buf) else None
    if decoded is None:
        raise ValueError(f"CompressedImage data ({len(buf)} bytes, format {fmt!r}) could not be decoded")
    return shrink_image(_decoded_to_rgb(decoded, fmt), reduction)


def _header(buf: np.ndarray) -> tuple[tuple[int, int], str] | None:
    """((width, height) [px], PIL mode) from a JPEG / PNG header without decoding the pixels; None if it does not
    read as one."""
    try:
        with PIL.Image.open(io.BytesIO(buf)) as header:
            return header.size, header.mode
    except (OSError, SyntaxError, ValueError):
        return None


def message_to_image(msg: Any, reduction: int = 1) -> np.ndarray:
    """Pixels of either an Image or a CompressedImage, told apart by their fields (``encoding`` vs ``format``),
    shrunk by ``reduction`` (``core.reduction``)."""
    if hasattr(msg, "format"):
        return compressed_image_to_array(msg, reduction)
    return shrink_image(image_to_array(msg), reduction)


def _default_encoding(image: np.ndarray) -> str:
    if image.ndim == 3 and image.shape[2] == 3 and image.dtype == np.uint8:
        return "rgb8"
    if image.ndim == 2 and image.dtype in (np.uint8, np.uint16):
        return "mono8" if image.dtype == np.uint8 else "mono16"
    raise ValueError(f"image must be (H, W, 3) uint8 RGB or (H, W) uint8/uint16 mono, got {image.shape} {image.dtype}")


def array_to_image(image: np.ndarray, *, stamp_ns: int, frame_id: str, types: MessageTypes,
                   encoding: str | None = None) -> Any:
    """sensor_msgs/Image (unpadded rows, little-endian) of an array.

    Args:
        image: (H, W, 3) uint8 RGB, or (H, W) uint8 / uint16 mono.
        stamp_ns: header stamp [ns]; frame_id: the camera's optical frame; types: message classes of the flavour.
        encoding: ``rgb8`` or ``bgr8`` for colour, ``mono8`` / ``mono16`` for mono; default from the array.

    Raises:
        ValueError: on an array shape/dtype no encoding fits, or an encoding that does not match the array.
    """
    img = np.asarray(image)
    encoding = encoding or _default_encoding(img)
    expected = {"rgb8": (3, np.uint8), "bgr8": (3, np.uint8), "mono8": (2, np.uint8), "mono16": (2, np.uint16)}
    if encoding not in expected:
        raise ValueError(f"array_to_image encoding must be one of {sorted(expected)}, got {encoding!r}")
    ndim, dtype = expected[encoding]
    if img.ndim != ndim or img.dtype != dtype or (ndim == 3 and img.shape[2] != 3):
        raise ValueError(f"encoding {encoding!r} needs a {'(H, W, 3)' if ndim == 3 else '(H, W)'} {np.dtype(dtype)} "
                         f"array, got {img.shape} {img.dtype}")
    pixels = img[:, :, ::-1] if encoding == "bgr8" else img
    pixels = np.ascontiguousarray(pixels, dtype=np.dtype(dtype).newbyteorder("<"))
    height, width = img.shape[:2]
    return types.new(types.Image, header=types.header(stamp_ns=stamp_ns, frame_id=frame_id), height=height,
                     width=width, encoding=encoding, is_bigendian=0, step=pixels.nbytes // max(height, 1),
                     data=types.uint8_array(pixels))


def array_to_compressed_image(image: np.ndarray, *, stamp_ns: int, frame_id: str, types: MessageTypes,
                              format: str = "jpeg", quality: int = 90) -> Any:
    """sensor_msgs/CompressedImage of an array, encoded with OpenCV.

    Args:
        image: (H, W, 3) uint8 RGB or (H, W) uint8 mono (PNG also takes (H, W) uint16).
        stamp_ns: header stamp [ns]; frame_id: the camera's optical frame; types: message classes of the flavour.
        format: ``jpeg`` or ``png``, written as the message's ``format``.
        quality: JPEG quality in [1, 100]; PNG is lossless and ignores it.

    Raises:
        ValueError: on another format, a quality outside [1, 100], or an array the format cannot hold.
    """
    img = np.asarray(image)
    if format not in ("jpeg", "png"):
        raise ValueError(f"compressed format must be 'jpeg' or 'png', got {format!r}")
    if not 1 <= quality <= 100:
        raise ValueError(f"JPEG quality must be in [1, 100], got {quality}")
    _default_encoding(img)
    if format == "jpeg" and img.dtype != np.uint8:
        raise ValueError(f"JPEG holds 8-bit images only, got {img.dtype}")
    bgr = cv2.cvtColor(img, cv2.COLOR_RGB2BGR) if img.ndim == 3 else img
    params = [cv2.IMWRITE_JPEG_QUALITY, int(quality)] if format == "jpeg" else []
    ok, encoded = cv2.imencode(".jpg" if format == "jpeg" else ".png", bgr, params)
    if not ok:
        raise ValueError(f"OpenCV could not encode a {img.shape} {img.dtype} image as {format}")
    return wrap_compressed_image(encoded.tobytes(), stamp_ns=stamp_ns, frame_id=frame_id, types=types, format=format)


def wrap_compressed_image(data: bytes, *, stamp_ns: int, frame_id: str, types: MessageTypes,
                          format: str = "jpeg") -> Any:
    """sensor_msgs/CompressedImage around already-encoded bytes (e.g. a nuScenes JPEG file), without re-encoding.

    Raises:
        ValueError: if ``format`` is not jpeg/png or the bytes do not start with that format's signature.
    """
    magic = {"jpeg": _JPEG_MAGIC, "png": _PNG_MAGIC}
    if format not in magic:
        raise ValueError(f"compressed format must be 'jpeg' or 'png', got {format!r}")
    if not bytes(data[: len(magic[format])]) == magic[format]:
        raise ValueError(f"data does not start with the {format} signature {magic[format]!r}: "
                         f"{bytes(data[:8])!r} ({len(data)} bytes)")
    return types.new(types.CompressedImage, header=types.header(stamp_ns=stamp_ns, frame_id=frame_id),
                     format=format, data=types.uint8_array(data))


def message_image_size(msg: Any) -> tuple[int, int]:
    """(width, height) [px] of an Image or a CompressedImage without decoding its pixels (a JPEG / PNG header).

    Raises:
        ValueError: if a CompressedImage's header does not read as an image.
    """
    if not hasattr(msg, "format"):
        return int(msg.width), int(msg.height)
    header = _header(uint8_view(msg.data))
    if header is None:
        raise ValueError(f"CompressedImage data ({len(msg.data)} bytes, format {str(msg.format)!r}) has no image "
                         f"header")
    return header[0]


def _checked_pixels(msg: Any, calibration: CameraCalibration | None, reduction: int) -> np.ndarray:
    image = message_to_image(msg, reduction)
    if calibration is not None:  # the header may have promised another size
        height, width = image.shape[:2]
        check_size_matches_calibration(width, height, reduced_calibration(calibration, reduction))
    return image


def deferred_camera_frame(msg: Any, *, camera: str, calibration: CameraCalibration | None = None) -> CameraFrame:
    """A ``CameraFrame`` of an Image or CompressedImage whose pixels are decoded on first use (most buffered
    frames never are); its ``size`` from the header. With ``calibration``, the size is checked now (ValueError)
    and again after decoding (ValueError on first use); without, a header that does not read leaves the size
    unknown and the error to the decoding."""
    try:
        size = message_image_size(msg)
    except ValueError:
        if calibration is not None:
            raise
        size = None
    if calibration is not None:
        check_size_matches_calibration(*size, calibration)
    return CameraFrame(stamp_to_ns(msg.header.stamp), camera, msg.header.frame_id,
                       decode=functools.partial(_checked_pixels, msg, calibration), size=size)
