"""Ego-motion flow per LiDAR point and the dynamic flow that remains after removing it (paper eqs. 2-3).

The points are given in one reference frame ``ref`` (the ego frame of their sweep). Each image of a pair has its own
camera pose ``T_cam_ref`` (ego pose at the image stamp composed with the camera extrinsics), so projecting a point into
both images as if it were static in the world gives the pixel displacement that the ego motion alone causes.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.ndimage import distance_transform_edt, maximum_filter, minimum_filter

from selfsup_motion_ros.core.geometry import project_points
from selfsup_motion_ros.core.types import CameraCalibration, NS_PER_S

MIN_DEPTH_M = 0.5


@dataclass
class CameraPair:
    """One camera's two adjacent frames used to label one sweep.

    Attributes:
        calibration: intrinsics (K, image size) of the camera.
        image0, image1: (H, W, 3) uint8 RGB frames at ``stamp0_ns`` < ``stamp1_ns``.
        T_cam0_ref, T_cam1_ref: (4, 4) transforms from the points' frame to the camera optical frame at each stamp.
        T_cam0_rate, T_cam1_rate: (4, 4) time derivatives of ``T_cam0_ref`` / ``T_cam1_ref`` at their stamps
            [1/s], if known: how each pose moves with its image's time (the rolling shutter's rows;
            ``labels.frame_interval`` fits the second image's time with it).
        readout_s: rolling-shutter readout, the first row's exposure to the last one's [s]; the stamps are the
            middle row's. Needs both rates (0: a global shutter).
        reduction: the images (and ``calibration``) are the camera's shrunk by this factor (``core.reduction``);
            the labels' pixel settings, in the camera's own pixels, are divided by it
            (``labels.config.MaskConfig.in_pixels_of``).
    """

    calibration: CameraCalibration
    image0: np.ndarray
    image1: np.ndarray
    stamp0_ns: int
    stamp1_ns: int
    T_cam0_ref: np.ndarray
    T_cam1_ref: np.ndarray
    T_cam0_rate: np.ndarray | None = None
    T_cam1_rate: np.ndarray | None = None
    readout_s: float = 0.0
    reduction: int = 1

    def __post_init__(self) -> None:
        cal = self.calibration
        expected = (cal.height, cal.width)
        for name in ("image0", "image1"):
            shape = getattr(self, name).shape
            if shape[:2] != expected:
                raise ValueError(f"camera {cal.camera}: {name} is {shape[1]}x{shape[0]} px but its camera info says "
                                 f"{cal.width}x{cal.height}")
        if not self.stamp1_ns > self.stamp0_ns:
            raise ValueError(f"camera {cal.camera}: second frame stamp {self.stamp1_ns} ns is not after the first "
                             f"{self.stamp0_ns} ns")
        for name in ("T_cam0_ref", "T_cam1_ref"):
            T = np.asarray(getattr(self, name))
            if T.shape != (4, 4) or not np.all(np.isfinite(T)):
                raise ValueError(f"camera {cal.camera}: {name} must be a finite (4, 4) transform, got {T!r}")
        for name in ("T_cam0_rate", "T_cam1_rate"):
            rate = getattr(self, name)
            if rate is not None and (np.shape(rate) != (4, 4) or not np.all(np.isfinite(rate))):
                raise ValueError(f"camera {cal.camera}: {name} must be a finite (4, 4) matrix, got {rate!r}")
        if not 0 <= self.readout_s < self.dt_s:
            raise ValueError(f"camera {cal.camera}: rolling-shutter readout must be in [0, {self.dt_s:.4f}) s (the "
                             f"frame spacing), got {self.readout_s}")
        if self.readout_s > 0 and (self.T_cam0_rate is None or self.T_cam1_rate is None):
            raise ValueError(f"camera {cal.camera}: a rolling-shutter readout needs T_cam0_rate and T_cam1_rate")

    @property
    def dt_s(self) -> float:
        """Image spacing [s]."""
        return (self.stamp1_ns - self.stamp0_ns) / NS_PER_S

    @property
    def projection0(self) -> np.ndarray:
        """(3, 4) projection matrix K [R | t] from the points' frame into the first image."""
        return np.asarray(self.calibration.K, dtype=np.float64) @ np.asarray(self.T_cam0_ref)[:3, :]


@dataclass
class EgoFlow:
    """Per-point projection into one image pair.

    Attributes:
        uv0: (N, 2) pixel of each point in the first image (NaN where not visible).
        ego: (N, 2) ego flow [px] = pixel in the second image - pixel in the first.
        visible: (N,) bool, in front of both cameras and inside both images.
        depth0: (N,) depth in the first camera [m].
    """

    uv0: np.ndarray
    ego: np.ndarray
    visible: np.ndarray
    depth0: np.ndarray

    def without(self, hidden: np.ndarray) -> EgoFlow:
        """The same projection with the (N,) bool ``hidden`` points not visible."""
        visible = self.visible & ~hidden
        uv0 = self.uv0.copy()
        uv0[~visible] = np.nan
        return EgoFlow(uv0=uv0, ego=self.ego, visible=visible, depth0=self.depth0)


def ego_flow(points: np.ndarray, pair: CameraPair, *, occlusion_block: int = 0) -> EgoFlow:
    """Project (N, 3+) points [m] (static in the world) into both images of ``pair``.

    Points behind either camera or outside either image are not visible; that is normal, not an error (a point
    whose ego flow takes it out of the second image has no correspondence there, and its flow is the border's). With
    ``occlusion_block`` > 0 [px], points hidden from this camera behind nearer points are not visible either: the
    LiDAR sits elsewhere on the roof, so it sees surfaces the camera does not, and their pixels show the occluder's
    flow (see ``occluded_points``).
    """
    if points.ndim != 2 or points.shape[1] < 3:
        raise ValueError(f"points must be (N, >=3), got shape {points.shape}")
    uv0, depth0 = _project(pair, points, second=False)
    width, height = pair.calibration.width, pair.calibration.height
    with np.errstate(invalid="ignore"):
        visible = (uv0[:, 0] >= 0) & (uv0[:, 0] <= width - 1) & (uv0[:, 1] >= 0) & (uv0[:, 1] <= height - 1)
    # only points in the first image need their second projection (a sixth of the sweep per camera)
    uv1 = np.full_like(uv0, np.nan)
    uv1[visible], _ = _project(pair, points[visible], second=True)
    with np.errstate(invalid="ignore"):  # a point that leaves the second image has no flow to measure
        visible &= (uv1[:, 0] >= 0) & (uv1[:, 0] <= width - 1) & (uv1[:, 1] >= 0) & (uv1[:, 1] <= height - 1)
    if occlusion_block > 0:
        visible &= ~occluded_points(uv0, depth0, visible, block=occlusion_block)
    uv0[~visible] = np.nan
    return EgoFlow(uv0=uv0, ego=uv1 - uv0, visible=visible, depth0=depth0)


def _project(pair: CameraPair, points: np.ndarray, *, second: bool) -> tuple[np.ndarray, np.ndarray]:
    """(N, 2) pixels and (N,) depths [m] of (N, 3+) points in the pair's first or second image. With a rolling
    shutter each point is posed at its row's exposure: stamp + readout * (row / (H - 1) - 0.5), the row from the
    stamp's projection (one step of the fixed point: a row moves by its pixel velocity times <= readout / 2)."""
    cal = pair.calibration
    T = pair.T_cam1_ref if second else pair.T_cam0_ref
    uv, depth = project_points(cal.K, T, points, min_depth=MIN_DEPTH_M)
    if pair.readout_s == 0 or len(points) == 0:
        return uv, depth
    rate = np.asarray(pair.T_cam1_rate if second else pair.T_cam0_rate)
    delay = pair.readout_s * (np.clip(uv[:, 1], 0, cal.height - 1) / max(cal.height - 1, 1) - 0.5)
    xyz = np.asarray(points[:, :3], dtype=np.float64)
    cam = xyz @ np.asarray(T)[:3, :3].T + np.asarray(T)[:3, 3] + delay[:, None] * (xyz @ rate[:3, :3].T + rate[:3, 3])
    return project_points(cal.K, np.eye(4), cam, min_depth=MIN_DEPTH_M)  # NaN delays (behind the camera) stay NaN


OCCLUSION_RELATIVE = 0.05
OCCLUSION_ABSOLUTE_M = 0.3


def _pixel_blocks(uv: np.ndarray, visible: np.ndarray, block: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Indices of the visible points and the (row, column) of their ``block`` x ``block`` pixel block."""
    idx = np.flatnonzero(visible)
    return idx, (uv[idx, 1] // block).astype(np.int64), (uv[idx, 0] // block).astype(np.int64)


def occluded_points(uv: np.ndarray, depth: np.ndarray, visible: np.ndarray, *, block: int) -> np.ndarray:
    """(N,) bool: visible points deeper than the nearest point of their ``block`` x ``block`` pixel block by more
    than 5 % + 0.3 m (a coarse z-buffer of the points themselves)."""
    idx, row, col = _pixel_blocks(uv, visible, block)
    occluded = np.zeros(len(visible), dtype=bool)
    if len(idx) == 0:
        return occluded
    _, cell = np.unique(row * (col.max() + 1) + col, return_inverse=True)
    nearest = np.full(cell.max() + 1, np.inf)
    np.minimum.at(nearest, cell, depth[idx])
    occluded[idx] = depth[idx] > nearest[cell] * (1 + OCCLUSION_RELATIVE) + OCCLUSION_ABSOLUTE_M
    return occluded


SILHOUETTE_RELATIVE = 0.3
SILHOUETTE_ABSOLUTE_M = 0.5


def silhouette_points(uv: np.ndarray, depth: np.ndarray, visible: np.ndarray, *, block: int) -> np.ndarray:
    """(N,) bool: visible points whose 3 x 3 neighbourhood of ``block`` x ``block`` pixel blocks holds points more
    than 30 % + 0.5 m apart in depth: a foreground silhouette, where optical flow bleeds from one surface into the
    other (DIS's patches straddle it) on either side."""
    idx, row, col = _pixel_blocks(uv, visible, block)
    out = np.zeros(len(visible), dtype=bool)
    if len(idx) == 0:
        return out
    shape = (row.max() + 1, col.max() + 1)
    nearest = np.full(shape, np.inf)
    farthest = np.zeros(shape)
    np.minimum.at(nearest, (row, col), depth[idx])
    np.maximum.at(farthest, (row, col), depth[idx])
    out[idx] = (maximum_filter(farthest, size=3, mode="constant")[row, col]
                > minimum_filter(nearest, size=3, mode="constant", cval=np.inf)[row, col] * (1 + SILHOUETTE_RELATIVE)
                + SILHOUETTE_ABSOLUTE_M)
    return out


def _check_inside(uv: np.ndarray, width: int, height: int) -> None:
    """ValueError unless every (N, 2) pixel position (u, v) lies inside a width x height image."""
    if uv.size and (np.nanmin(uv[:, 0]) < 0 or np.nanmax(uv[:, 0]) > width - 1
                    or np.nanmin(uv[:, 1]) < 0 or np.nanmax(uv[:, 1]) > height - 1):
        raise ValueError(f"sample positions must lie inside the {width}x{height} image, got u in "
                         f"[{np.nanmin(uv[:, 0])}, {np.nanmax(uv[:, 0])}], v in [{np.nanmin(uv[:, 1])}, "
                         f"{np.nanmax(uv[:, 1])}]")


def sample_bilinear(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear samples of an (H, W, C) array at (N, 2) pixel positions (u, v) inside the image; (N, C) float32."""
    height, width = image.shape[:2]
    _check_inside(uv, width, height)
    u0 = np.minimum(np.floor(uv[:, 0]).astype(np.int64), width - 2)
    v0 = np.minimum(np.floor(uv[:, 1]).astype(np.int64), height - 2)
    a = (uv[:, 0] - u0)[:, None].astype(np.float32)
    b = (uv[:, 1] - v0)[:, None].astype(np.float32)
    img = image.reshape(height, width, -1)
    top = img[v0, u0] * (1 - a) + img[v0, u0 + 1] * a
    bottom = img[v0 + 1, u0] * (1 - a) + img[v0 + 1, u0 + 1] * a
    return (top * (1 - b) + bottom * b).astype(np.float32)


@dataclass(frozen=True, eq=False)
class FlowField:
    """An optical flow kept at the resolution it was computed at: (h, w, 2) float32 ``values`` in pixels of the
    full-resolution image of ``image_size`` (width, height). Sampled where the points are, it never needs
    resizing to full resolution (at 1920 x 1080 that resize cost more than DIS itself)."""

    values: np.ndarray
    image_size: tuple[int, int]

    @classmethod
    def full_resolution(cls, flow: np.ndarray) -> FlowField:
        """The field of an (H, W, 2) flow [px] at the image's own resolution."""
        return cls(np.asarray(flow, dtype=np.float32), (flow.shape[1], flow.shape[0]))

    @classmethod
    def of(cls, flow: FlowField | np.ndarray) -> FlowField:
        """``flow`` itself, or the field of an (H, W, 2) full-resolution array [px]."""
        return flow if isinstance(flow, FlowField) else cls.full_resolution(flow)

    def at(self, uv: np.ndarray) -> np.ndarray:
        """(N, 2) float32 flow [px] at (N, 2) full-resolution pixel positions (u, v) inside the image (pixel centres
        aligned as by cv2.resize; positions between the image border and the working grid's outer centres take the
        border values). ValueError for a position outside the image."""
        width, height = self.image_size
        h, w = self.values.shape[:2]
        if (w, h) == (width, height):
            return sample_bilinear(self.values, uv)
        _check_inside(uv, width, height)
        scaled = (np.asarray(uv, dtype=np.float64) + 0.5) * (w / width, h / height) - 0.5
        return sample_bilinear(self.values, np.clip(scaled, 0.0, (w - 1, h - 1)))

    def full(self) -> np.ndarray:
        """(H, W, 2) float32 flow [px] at full resolution (for pictures)."""
        width, height = self.image_size
        if self.values.shape[:2] == (height, width):
            return self.values
        return cv2.resize(self.values, (width, height), interpolation=cv2.INTER_LINEAR)


def dynamic_flow(flow: FlowField | np.ndarray, projection: EgoFlow) -> np.ndarray:
    """(N, 2) dynamic flow [px] = optical flow at each visible point's pixel - its ego flow; NaN where not visible.

    Args:
        flow: the pair's optical flow, a ``FlowField`` or an (H, W, 2) full-resolution array [px].
        projection: the points' ``ego_flow`` for the same pair.
    """
    field = FlowField.of(flow)
    out = np.full(projection.ego.shape, np.nan, dtype=np.float32)
    vis = projection.visible
    out[vis] = field.at(projection.uv0[vis]) - projection.ego[vis]
    return out


def dense_ego_flow(projection: EgoFlow, width: int, height: int, *, cell: int = 8,
                   size: tuple[int, int] | None = None) -> np.ndarray:
    """(h, w, 2) float32 ego flow [px of the width x height image] densified from the points' ego flow, to seed
    the optical flow; (w, h) = ``size`` (a flow's working resolution), default the image's own.

    Per ``cell`` x ``cell`` pixel block the nearest point (the foreground) gives the block's ego flow; blocks without a
    point take the nearest block's; the block grid is then interpolated bilinearly. Zero if no point is visible.
    """
    out_w, out_h = size if size is not None else (width, height)
    rows, cols = -(-height // cell), -(-width // cell)
    vis = np.flatnonzero(projection.visible)
    if len(vis) == 0:
        return np.zeros((out_h, out_w, 2), dtype=np.float32)
    block = (projection.uv0[vis, 1] // cell).astype(np.int64) * cols + (projection.uv0[vis, 0] // cell).astype(np.int64)
    # nearest point per block: sort by depth, keep each block's first
    order = np.lexsort((projection.depth0[vis], block))
    first = np.r_[True, block[order][1:] != block[order][:-1]]
    grid = np.zeros((rows * cols, 2), dtype=np.float32)
    filled = np.zeros(rows * cols, dtype=bool)
    grid[block[order][first]] = projection.ego[vis[order][first]]
    filled[block[order][first]] = True
    _, (ri, ci) = distance_transform_edt(~filled.reshape(rows, cols), return_indices=True)
    grid = grid.reshape(rows, cols, 2)[ri, ci]
    # The block grid spans cols * cell x rows * cell full-resolution pixels; the image is its top-left part.
    span = (max(out_w, round(cols * cell * out_w / width)), max(out_h, round(rows * cell * out_h / height)))
    dense = cv2.resize(grid, span, interpolation=cv2.INTER_LINEAR)
    return np.ascontiguousarray(dense[:out_h, :out_w])
