"""What real rigs add to clean simulated sensor data (``sim.realism``): rolling shutter, lens distortion, exposure
changes, camera stamp offsets and ego-pose noise. Each effect draws from its own seeded stream, so a scene stays the
same for a seed whichever workers render it."""

from __future__ import annotations

import math

import cv2
import numpy as np

from selfsup_motion_ros.core.geometry import yaw_to_rotation
from selfsup_motion_ros.sim.camera import Camera
from selfsup_motion_ros.sim.config import RealismConfig
from selfsup_motion_ros.sim.world import World

_EXPOSURE_STREAM, _STAMP_STREAM, _POSE_STREAM = 2, 3, 4  # seed-sequence keys (the LiDAR noise is stream 1)


def shutter_bands(height: int, t: float, *, readout_s: float, bands: int) -> list[tuple[int, int, float]]:
    """(top, bottom, time) of each of ``bands`` horizontal bands (at most one per row) of a ``height``-row image
    whose rows are exposed over ``readout_s`` from top to bottom, the middle row at scene time ``t`` [s]: rows
    [top, bottom) at their middle row's time (never before the scene's start at 0)."""
    edges = np.unique(np.linspace(0, height, min(bands, height) + 1).round().astype(int))
    out = []
    for top, bottom in zip(edges[:-1], edges[1:]):
        middle = (top + bottom - 1) / 2 / max(height - 1, 1)  # 0 at the top row, 1 at the bottom one
        out.append((int(top), int(bottom), max(t + readout_s * (middle - 0.5), 0.0)))
    return out


def render_rolling_shutter(camera: Camera, world: World, t: float, *, readout_s: float, bands: int) -> np.ndarray:
    """(H, W, 3) uint8 image whose rows are exposed over ``readout_s`` from top to bottom, the middle row at scene
    time ``t`` [s]: the ``shutter_bands``, each rendered alone at its time, so the cost grows with the bands' count
    only by a per-band overhead."""
    if readout_s <= 0 or bands == 1:
        return camera.render(world, t, buffers=False).image
    image = np.empty((camera.height, camera.width, 3), np.uint8)
    for top, bottom, exposure in shutter_bands(camera.height, t, readout_s=readout_s, bands=bands):
        image[top:bottom] = camera.band(top, bottom).render(world, exposure, buffers=False).image
    return image


def distortion_maps(K: np.ndarray, D: np.ndarray, size: tuple[int, int], *, iterations: int = 20
                    ) -> tuple[np.ndarray, np.ndarray]:
    """``cv2.remap`` maps that distort a pinhole image: for each pixel of the distorted (W, H) image, where its ray
    falls in the undistorted one (the inverse of what a rectifier does), float32 (H, W) each. The plumb_bob model
    (k1, k2, p1, p2, k3) is inverted by fixed-point iteration in normalised coordinates."""
    k1, k2, p1, p2, k3 = (float(v) for v in np.asarray(D, np.float64)[:5])
    width, height = size
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    xd, yd = (u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1]
    x, y = xd.copy(), yd.copy()
    for _ in range(iterations):  # x_d = x * radial + tangential(x, y): solve for x, y
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        x, y = (xd - dx) / radial, (yd - dy) / radial
    return (x * K[0, 0] + K[0, 2]).astype(np.float32), (y * K[1, 1] + K[1, 2]).astype(np.float32)


def distort(image: np.ndarray, maps: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """The image as the lens of ``maps`` (``distortion_maps``) would record it; outside the render: black."""
    return cv2.remap(image, maps[0], maps[1], interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)


def exposure_gain(config: RealismConfig, *, seed: int, camera_index: int, frame_index: int) -> float:
    """Brightness gain of one image (1 without ``exposure_jitter``), clipped to [0.5, 1.5]."""
    if config.exposure_jitter == 0:
        return 1.0
    rng = np.random.default_rng([seed, _EXPOSURE_STREAM, camera_index, frame_index])
    return float(np.clip(1.0 + config.exposure_jitter * rng.standard_normal(), 0.5, 1.5))


def apply_gain(image: np.ndarray, gain: float) -> np.ndarray:
    if gain == 1.0:
        return image
    return np.clip(image.astype(np.float32) * gain, 0, 255).astype(np.uint8)


def camera_stamp_offset_s(config: RealismConfig, *, seed: int, camera_index: int, frame_index: int) -> float:
    """How much later than its exposure one image is stamped [s]."""
    if config.camera_stamp_jitter == 0:
        return config.camera_stamp_offset
    rng = np.random.default_rng([seed, _STAMP_STREAM, camera_index, frame_index])
    return config.camera_stamp_offset + config.camera_stamp_jitter * float(rng.standard_normal())


def noisy_pose(config: RealismConfig, T_map_base: np.ndarray, *, seed: int, stamp_ns: int) -> np.ndarray:
    """The ego pose as a localisation with ``pose_noise_m`` / ``pose_noise_deg`` error would publish it at
    ``stamp_ns`` (the same stamp always gets the same error)."""
    if config.pose_noise_m == 0 and config.pose_noise_deg == 0:
        return T_map_base
    rng = np.random.default_rng([seed, _POSE_STREAM, stamp_ns % (1 << 62)])
    dx, dy, dyaw = rng.standard_normal(3)
    noisy = T_map_base.copy()
    noisy[:3, :3] = yaw_to_rotation(math.radians(config.pose_noise_deg) * dyaw) @ T_map_base[:3, :3]
    noisy[:2, 3] += config.pose_noise_m * np.array([dx, dy])
    return noisy
