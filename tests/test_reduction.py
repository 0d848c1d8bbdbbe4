"""Images shrunk by a power of two and the intrinsics that go with them (core.reduction), camera frames that
decode at a reduction, and the reduction a sweep's cameras get (labels.flow.max_sweep_pixels)."""

from __future__ import annotations

import numpy as np
import pytest

from selfsup_motion_ros.adapters.image import (array_to_compressed_image, array_to_image, deferred_camera_frame,
                                               message_to_image)
from selfsup_motion_ros.core.geometry import project_points
from selfsup_motion_ros.core.reduction import reduced_calibration, reduced_size, shrink_image
from selfsup_motion_ros.core.types import CameraCalibration, CameraFrame
from selfsup_motion_ros.labels.config import FlowConfig

K = np.array([[800.0, 0.0, 959.5], [0.0, 790.0, 539.5], [0.0, 0.0, 1.0]])


def _calibration(width=1920, height=1080, K=K, P=None):
    return CameraCalibration(camera="front", frame_id="front_optical", width=width, height=height, K=K, P=P,
                             D=np.array([-0.28, 0.08, 0.0, 0.0, 0.0]), distortion_model="plumb_bob")


def test_reduced_size_rounds_up_like_a_jpeg_decoder():
    assert reduced_size(1920, 1080, 1) == (1920, 1080)
    assert reduced_size(1920, 1080, 2) == (960, 540)
    assert reduced_size(1242, 375, 2) == (621, 188)
    assert reduced_size(1242, 375, 8) == (156, 47)
    for bad in (0, 3, 16, 1.5):
        with pytest.raises(ValueError, match=f"one of \\(1, 2, 4, 8\\), got {bad}"):
            reduced_size(1920, 1080, bad)


def test_reduced_calibration_hand_computed_and_distortion_kept():
    P = np.c_[K, [10.0, 0.0, 0.0]]
    half = reduced_calibration(_calibration(P=P), 2)
    assert (half.width, half.height) == (960, 540)
    # fx / 2, cx' = (cx + 0.5) / 2 - 0.5: the centre of a 1920 px row (959.5) is the centre of a 960 px one (479.5)
    np.testing.assert_allclose(half.K, [[400.0, 0.0, 479.5], [0.0, 395.0, 269.5], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(half.P[:, 3], [5.0, 0.0, 0.0])
    np.testing.assert_array_equal(half.D, _calibration().D)
    assert half.distortion_model == "plumb_bob" and half.camera == "front"
    full = _calibration()
    assert reduced_calibration(full, 1) is full


def test_a_point_lands_on_the_same_spot_of_the_shrunk_image():
    rng = np.random.default_rng(0)
    points = np.c_[rng.uniform(-5, 5, (50, 2)), rng.uniform(3, 30, 50)]
    odd = _calibration(width=1241, height=375, K=np.array([[721.0, 0, 609.6], [0, 721.0, 172.9], [0, 0, 1.0]]))
    for calibration in (_calibration(), odd):
        for r in (2, 4, 8):
            small = reduced_calibration(calibration, r)
            uv, _ = project_points(calibration.K, np.eye(4), points)
            uv_small, _ = project_points(small.K, np.eye(4), points)
            # pixel centres counted from the corner, every side shrunk by exactly r (an odd side's last pixel is
            # part image, part border)
            np.testing.assert_allclose(uv_small, (uv + 0.5) / r - 0.5, atol=1e-12)


def test_shrink_image_averages_blocks_hand_computed():
    image = np.arange(4 * 6, dtype=np.uint8).reshape(4, 6) * 10
    small = shrink_image(image, 2)
    assert small.shape == (2, 3)
    np.testing.assert_allclose(small, [[35, 55, 75], [155, 175, 195]], atol=0.5)
    odd = np.array([[0, 40, 80], [120, 160, 200]], np.uint8)  # 3 wide: the last block is its column repeated
    np.testing.assert_allclose(shrink_image(odd, 2), [[80, 140]], atol=0.5)
    rgb = np.zeros((5, 7, 3), np.uint8)
    assert shrink_image(rgb, 2).shape == (3, 4, 3)
    assert shrink_image(rgb, 1) is rgb


def _scene_image(width=128, height=96):
    u, v = np.meshgrid(np.arange(width), np.arange(height))
    image = np.stack([u * 2, v * 2, (u + v) % 256], axis=-1).astype(np.uint8)
    image[30:60, 40:90] = (220, 30, 80)
    return image


def _block_means(image: np.ndarray, r: int) -> np.ndarray:
    """The mean of every r x r block, an odd side's last blocks over the edge repeated (computed apart from
    ``shrink_image``)."""
    height, width = image.shape[:2]
    padded = np.pad(image.astype(np.float64), ((0, -height % r), (0, -width % r), (0, 0)), mode="edge")
    h, w = padded.shape[0] // r, padded.shape[1] // r
    return padded.reshape(h, r, w, r, -1).mean(axis=(1, 3))


@pytest.mark.parametrize("fmt", ["jpeg", "png", "raw"])
@pytest.mark.parametrize("reduction", [2, 4])
@pytest.mark.parametrize("size", [(128, 96), (127, 95)])
def test_a_message_decodes_shrunk_to_the_means_of_its_blocks(types, fmt, reduction, size):
    image = _scene_image(*size)
    msg = (array_to_image(image, stamp_ns=1, frame_id="cam", types=types) if fmt == "raw" else
           array_to_compressed_image(image, stamp_ns=1, frame_id="cam", types=types, format=fmt))
    small = message_to_image(msg, reduction)
    assert small.shape[:2] == reduced_size(*size, reduction)[::-1] and small.shape[2] == 3
    # lossless formats: the block means to rounding; a JPEG's scaled decoding: close to them
    error = np.abs(small - _block_means(image, reduction))
    assert error.mean() < (4.0 if fmt == "jpeg" else 0.51), error.mean()


@pytest.mark.parametrize("fmt", ["jpeg", "png"])
@pytest.mark.parametrize("reduction", [2, 4])
def test_the_reduced_intrinsics_put_a_pixel_where_the_shrunk_image_has_it(types, fmt, reduction):
    """A bright spot at a known pixel of an odd-sized image is found in the decoded, shrunk image where the reduced
    K projects the ray through it."""
    width, height = 243, 131
    calibration = _calibration(width=width, height=height,
                               K=np.array([[200.0, 0.0, 120.3], [0.0, 200.0, 64.8], [0.0, 0.0, 1.0]]))
    u, v = np.meshgrid(np.arange(width), np.arange(height))
    spot_u, spot_v = 181.0, 97.0  # a pixel centre near the far corner, where a wrong scale shows most
    grey = 255.0 * np.exp(-((u - spot_u) ** 2 + (v - spot_v) ** 2) / (2 * 6.0 ** 2))
    image = np.repeat(grey.astype(np.uint8)[..., None], 3, axis=2)
    msg = array_to_compressed_image(image, stamp_ns=1, frame_id="cam", types=types, format=fmt)
    small = message_to_image(msg, reduction)[..., 0].astype(np.float64)
    vs, us = np.mgrid[:small.shape[0], :small.shape[1]]
    found = np.array([(us * small).sum(), (vs * small).sum()]) / small.sum()
    ray = np.linalg.solve(calibration.K, [spot_u, spot_v, 1.0])
    expected, _ = project_points(reduced_calibration(calibration, reduction).K, np.eye(4), ray[None] * 10.0)
    np.testing.assert_allclose(found, expected[0], atol=0.1)


def test_a_mono_jpeg_stays_mono_when_shrunk(types):
    mono = _scene_image()[..., 0]
    msg = array_to_compressed_image(mono, stamp_ns=1, frame_id="cam", types=types, format="jpeg")
    assert message_to_image(msg, 2).shape == (48, 64)


def test_a_deferred_frame_decodes_at_the_reduction_asked_and_checks_its_size(types):
    image = _scene_image()
    calibration = _calibration(width=128, height=96, K=np.eye(3))
    msg = array_to_compressed_image(image, stamp_ns=5, frame_id="cam", types=types, format="jpeg")
    frame = deferred_camera_frame(msg, camera="front", calibration=calibration)
    small = frame.pixels(2)
    assert small.shape == (48, 64, 3) and frame.decoded and frame.pixels(2) is small  # made once
    assert frame.image.shape == (96, 128, 3)  # another reduction: decoded again
    given = CameraFrame(5, "front", "cam", image)
    assert given.pixels(4).shape == (24, 32, 3) and given.image is image  # the given pixels are kept


def test_the_sweep_reduction_keeps_small_rigs_and_halves_six_hd_cameras():
    flow = FlowConfig()  # scale 0.5, at most 800,000 flow pixels a sweep
    assert flow.sweep_reduction([(800, 450)] * 6) == 1  # the simulator: 6 x 400 x 225 = 540,000
    assert flow.sweep_reduction([(1280, 720)] * 3) == 1  # 3 x 640 x 360 = 691,200
    assert flow.sweep_reduction([(1920, 1080)]) == 1
    assert flow.sweep_reduction([(1920, 1080)] * 6) == 2  # 6 x 960 x 540 = 3.1 M -> 6 x 480 x 270 = 777,600
    assert flow.sweep_reduction([(1600, 900)] * 6) == 2
    assert flow.sweep_reduction([(3840, 2160)] * 6) == 4
    # twelve cameras: 6 x 240 x 135 + 6 x 480 x 270 = 972,000 at 4 is still too many
    assert flow.sweep_reduction([(1920, 1080)] * 6 + [(3840, 2160)] * 6) == 8
    assert flow.sweep_reduction([(10000, 10000)] * 20) == 8  # none is enough: the most there is
    assert flow.sweep_reduction([]) == 1
    assert FlowConfig(max_sweep_pixels=0).sweep_reduction([(3840, 2160)] * 6) == 1  # never shrunk
    assert FlowConfig(max_width=480).sweep_reduction([(1920, 1080)] * 6) == 1  # the width cap already fits
    with pytest.raises(ValueError, match="max_sweep_pixels must be >= 0 .* got -1"):
        FlowConfig(max_sweep_pixels=-1)


def test_pixel_settings_follow_the_cameras_own_pixels():
    from selfsup_motion_ros.labels.config import MaskConfig

    config = MaskConfig(tau_2d=5.0, min_tau_2d=1.2, lift_flow_noise=0.5, refine_inlier_px=2.0, occlusion_block=16,
                        silhouette_block=0, tau_3d=1.0)
    half = config.in_pixels_of(2)
    assert (half.tau_2d, half.min_tau_2d, half.lift_flow_noise, half.refine_inlier_px) == (2.5, 0.6, 0.25, 1.0)
    assert (half.occlusion_block, half.silhouette_block) == (8, 0)  # 0 stays off
    assert half.tau_3d == 1.0 and half.object_vote == config.object_vote  # metres and shares do not change
    assert config.in_pixels_of(8).occlusion_block == 2 and MaskConfig(occlusion_block=3).in_pixels_of(8).occlusion_block == 1
    assert config.in_pixels_of(1) is config
