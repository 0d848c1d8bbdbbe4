"""Image / CompressedImage <-> numpy on rclpy and rosbags messages: encodings, step padding, bad input."""

from __future__ import annotations


import cv2
import numpy as np
import pytest

from selfsup_motion_ros.adapters.image import (
    array_to_compressed_image,
    array_to_image,
    check_size_matches_calibration,
    compressed_image_to_array,
    deferred_camera_frame,
    image_to_array,
    message_image_size,
    message_to_image,
    wrap_compressed_image,
)
from selfsup_motion_ros.adapters.msg_types import rosbags_message_types
from selfsup_motion_ros.core.types import CameraCalibration, CameraFrame

# A 2x3 RGB image with distinct channel values.
RGB = np.array([[[255, 0, 0], [0, 255, 0], [0, 0, 255]],
                [[10, 20, 30], [40, 50, 60], [70, 80, 90]]], dtype=np.uint8)


def make_image(types, pixels: np.ndarray, encoding: str, *, pad: int = 0, bigendian: bool = False):
    """An Image whose rows are the pixel bytes followed by ``pad`` bytes of 0xEE (built without the code under test)."""
    height, width = pixels.shape[:2]
    row = pixels.reshape(height, -1)
    if pixels.dtype == np.uint16:
        row = pixels.astype(">u2" if bigendian else "<u2").reshape(height, -1).view(np.uint8)
    data = np.hstack([row.view(np.uint8), np.full((height, pad), 0xEE, dtype=np.uint8)])
    return types.new(types.Image, header=types.header(stamp_ns=7, frame_id="cam_front"), height=height, width=width,
                     encoding=encoding, is_bigendian=int(bigendian), step=data.shape[1],
                     data=types.uint8_array(data.tobytes()))


@pytest.mark.parametrize("encoding, pixels", [
    ("rgb8", RGB),
    ("bgr8", RGB[:, :, ::-1]),
    ("rgba8", np.dstack([RGB, np.full((2, 3), 128, np.uint8)])),
    ("bgra8", np.dstack([RGB[:, :, ::-1], np.full((2, 3), 128, np.uint8)])),
])
@pytest.mark.parametrize("pad", [0, 5])
def test_colour_encodings_to_rgb(types, encoding, pixels, pad):
    out = image_to_array(make_image(types, np.ascontiguousarray(pixels), encoding, pad=pad))
    assert out.dtype == np.uint8 and out.flags.c_contiguous
    np.testing.assert_array_equal(out, RGB)


@pytest.mark.parametrize("encoding", ["mono16", "16UC1"])
@pytest.mark.parametrize("bigendian", [False, True])
def test_mono16_stays_2d_uint16(types, encoding, bigendian):
    depth = np.array([[0, 1, 65535], [256, 4097, 300]], dtype=np.uint16)
    out = image_to_array(make_image(types, depth, encoding, pad=2, bigendian=bigendian))
    assert out.dtype == np.uint16
    np.testing.assert_array_equal(out, depth)


def test_mono8_stays_2d(types):
    mono = np.array([[1, 2, 3], [4, 5, 6]], dtype=np.uint8)
    out = message_to_image(make_image(types, mono, "mono8", pad=1))
    np.testing.assert_array_equal(out, mono)


def test_bad_raw_images(types):
    with pytest.raises(ValueError, match="'yuv422'"):
        image_to_array(make_image(types, RGB[:, :, :2].copy(), "yuv422"))
    msg = make_image(types, RGB, "rgb8")
    msg.height = 3
    with pytest.raises(ValueError, match=r"18 bytes, expected step \* height = 9 \* 3 = 27"):
        image_to_array(msg)
    msg = make_image(types, RGB, "rgb8")
    msg.step = 8
    with pytest.raises(ValueError, match="step 8 is smaller than .* 9"):
        image_to_array(msg)


@pytest.mark.parametrize("encoding", [None, "bgr8"])
def test_array_to_image_round_trip(types, encoding):
    msg = array_to_image(RGB, stamp_ns=11, frame_id="cam_front", types=types, encoding=encoding)
    assert msg.encoding == (encoding or "rgb8") and msg.step == 9
    np.testing.assert_array_equal(image_to_array(msg), RGB)


def test_array_to_image_mono_and_bad_input(types):
    depth = np.array([[1, 2], [3, 65000]], dtype=np.uint16)
    msg = array_to_image(depth, stamp_ns=1, frame_id="c", types=types)
    assert msg.encoding == "mono16" and msg.step == 4
    np.testing.assert_array_equal(image_to_array(msg), depth)
    with pytest.raises(ValueError, match="float32"):
        array_to_image(np.zeros((2, 2, 3), np.float32), stamp_ns=1, frame_id="c", types=types)
    with pytest.raises(ValueError, match="'mono8' needs"):
        array_to_image(RGB, stamp_ns=1, frame_id="c", types=types, encoding="mono8")


def _smooth_rgb(height: int = 32, width: int = 48) -> np.ndarray:
    v, u = np.mgrid[0:height, 0:width]
    return np.dstack([u * 5, v * 7, np.full_like(u, 100)]).astype(np.uint8)


def test_jpeg_round_trip_is_rgb(types):
    image = _smooth_rgb()
    msg = array_to_compressed_image(image, stamp_ns=3, frame_id="cam_front", types=types, quality=95)
    assert msg.format == "jpeg"
    out = message_to_image(msg)
    assert out.shape == image.shape and out.dtype == np.uint8
    # Lossy, but a channel swap would be off by ~100 on average.
    assert np.abs(out.astype(int) - image).mean() < 3


def test_png_round_trip_is_exact(types):
    image = _smooth_rgb()
    np.testing.assert_array_equal(compressed_image_to_array(
        array_to_compressed_image(image, stamp_ns=3, frame_id="c", types=types, format="png")), image)
    depth = np.arange(12, dtype=np.uint16).reshape(3, 4) * 5000
    np.testing.assert_array_equal(compressed_image_to_array(
        array_to_compressed_image(depth, stamp_ns=3, frame_id="c", types=types, format="png")), depth)


def test_wrap_existing_jpeg_bytes_and_image_transport_format(types):
    ok, jpeg = cv2.imencode(".jpg", cv2.cvtColor(_smooth_rgb(), cv2.COLOR_RGB2BGR))
    assert ok
    msg = wrap_compressed_image(jpeg.tobytes(), stamp_ns=9, frame_id="cam_front", types=types)
    assert bytes(msg.data) == jpeg.tobytes()
    msg.format = "rgb8; jpeg compressed bgr8"
    assert np.abs(compressed_image_to_array(msg).astype(int) - _smooth_rgb()).mean() < 3
    with pytest.raises(ValueError, match="jpeg signature"):
        wrap_compressed_image(b"\x89PNG\r\n\x1a\nrest", stamp_ns=9, frame_id="c", types=types)


def test_bad_compressed_images(types):
    msg = wrap_compressed_image(b"\xff\xd8\xff" + b"garbage" * 10, stamp_ns=1, frame_id="c", types=types)
    with pytest.raises(ValueError, match=r"73 bytes, format 'jpeg'\) could not be decoded"):
        compressed_image_to_array(msg)
    msg.format = "tiff"
    with pytest.raises(ValueError, match="'tiff'"):
        compressed_image_to_array(msg)
    msg.format = "16UC1; compressedDepth png"
    with pytest.raises(ValueError, match="compressedDepth"):
        compressed_image_to_array(msg)
    with pytest.raises(ValueError, match="'webp'"):
        array_to_compressed_image(RGB, stamp_ns=1, frame_id="c", types=types, format="webp")
    with pytest.raises(ValueError, match="quality"):
        array_to_compressed_image(RGB, stamp_ns=1, frame_id="c", types=types, quality=0)


def test_rosbags_cdr_round_trip(jazzy_typestore):
    store = jazzy_typestore
    msg = array_to_image(RGB, stamp_ns=5, frame_id="cam_front", types=rosbags_message_types(store))
    cdr = store.serialize_cdr(msg, "sensor_msgs/msg/Image")
    np.testing.assert_array_equal(image_to_array(store.deserialize_cdr(cdr, "sensor_msgs/msg/Image")), RGB)


def test_check_size_matches_calibration():
    calib = CameraCalibration(camera="cam_front", frame_id="cam_front", width=3, height=2, K=np.eye(3))
    check_size_matches_calibration(3, 2, calib)
    with pytest.raises(ValueError, match="'cam_front' is 4x2 but its CameraInfo says 3x2"):
        check_size_matches_calibration(4, 2, calib)


@pytest.mark.parametrize("fmt", ["jpeg", "png"])
def test_image_size_from_the_header_and_deferred_decoding(types, fmt):
    pixels = np.zeros((48, 64, 3), np.uint8)
    pixels[10:20, 5:30] = (200, 40, 90)
    compressed = array_to_compressed_image(pixels, stamp_ns=7, frame_id="cam_front", types=types, format=fmt)
    raw = array_to_image(pixels, stamp_ns=7, frame_id="cam_front", types=types)
    assert message_image_size(compressed) == message_image_size(raw) == (64, 48)
    calib = CameraCalibration(camera="cam_front", frame_id="cam_front", width=64, height=48, K=np.eye(3))
    for msg in (compressed, raw):
        frame = deferred_camera_frame(msg, camera="front", calibration=calib)
        assert (frame.stamp_ns, frame.camera, frame.frame_id, frame.decoded) == (7, "front", "cam_front", False)
        assert frame.image is frame.image and frame.decoded  # decoded once, on first use
        assert frame.image.shape == pixels.shape and np.abs(frame.image.astype(int) - pixels).mean() < 4  # JPEG
    with pytest.raises(ValueError, match="is 64x48 but its CameraInfo says 32x24"):
        deferred_camera_frame(compressed, camera="front", calibration=CameraCalibration(
            camera="cam_front", frame_id="cam_front", width=32, height=24, K=np.eye(3)))


def test_deferred_frame_of_bad_bytes_fails_on_use_every_time(types):
    good = array_to_compressed_image(np.zeros((8, 8, 3), np.uint8), stamp_ns=1, frame_id="cam", types=types)
    garbage = wrap_compressed_image(b"\xff\xd8\xff" + b"\x00" * 40, stamp_ns=1, frame_id="cam", types=types,
                                    format="jpeg")
    with pytest.raises(ValueError, match="no image header"):
        message_image_size(garbage)
    truncated = wrap_compressed_image(bytes(good.data)[:40], stamp_ns=1, frame_id="cam", types=types, format="jpeg")
    frame = deferred_camera_frame(truncated, camera="cam")  # no calibration: nothing read until used
    for _ in range(2):
        with pytest.raises(ValueError):
            frame.image
    assert not frame.decoded
    with pytest.raises(ValueError, match="exactly one"):
        CameraFrame(1, "cam", "cam")
