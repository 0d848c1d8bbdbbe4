"""Rigid-body geometry: SE(3) matrices, quaternions and pinhole projection.

Conventions: quaternions are (x, y, z, w) as in geometry_msgs; a transform ``T_a_b`` is a (4, 4) float64 matrix that
maps points expressed in frame ``b`` into frame ``a`` (``p_a = T_a_b @ p_b``). Lengths are metres, angles radians.
Quaternion <-> matrix conversions are scipy's ``Rotation`` behind the project's conventions and checks.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

_NORM_EPS = 1e-12


def quat_to_rotation(quat: np.ndarray) -> np.ndarray:
    """Rotation matrix of a quaternion.

    Args:
        quat: (..., 4) quaternion (x, y, z, w); normalised here.

    Returns:
        (..., 3, 3) rotation matrix.

    Raises:
        ValueError: if the last axis is not 4 long, or a quaternion is not finite or has (near) zero norm.
    """
    q = np.asarray(quat, dtype=np.float64)
    if q.ndim == 0 or q.shape[-1] != 4:
        raise ValueError(f"quaternion must have 4 components (x, y, z, w), got shape {q.shape}")
    if not np.isfinite(q).all():
        raise ValueError(f"quaternion not finite: {q.tolist()}")
    norm = np.linalg.norm(q, axis=-1)
    if np.any(norm < _NORM_EPS):
        raise ValueError(f"quaternion of zero norm: {q.tolist()}")
    # Rotation takes (4,) or (N, 4) and normalises; other batch shapes go through (N, 4) and back.
    flat = q.reshape(-1, 4) if q.ndim > 1 else q
    return Rotation.from_quat(flat).as_matrix().reshape(q.shape[:-1] + (3, 3))


def rotation_to_quat(rot: np.ndarray) -> np.ndarray:
    """Quaternion of a rotation matrix.

    Args:
        rot: (3, 3) rotation matrix (a slightly non-orthogonal one is projected onto the nearest rotation).

    Returns:
        (4,) unit quaternion (x, y, z, w) with w >= 0 (at w == 0, the first non-zero component positive).

    Raises:
        ValueError: if ``rot`` is not (3, 3), not finite, or not a proper rotation (determinant <= 0).
    """
    m = np.asarray(rot, dtype=np.float64)
    if m.shape != (3, 3):
        raise ValueError(f"rotation must be (3, 3), got {m.shape}")
    if not np.isfinite(m).all():
        raise ValueError(f"rotation not finite: {m.tolist()}")
    return Rotation.from_matrix(m).as_quat(canonical=True)


def se3(rotation: np.ndarray | None = None, translation: np.ndarray | None = None) -> np.ndarray:
    """(..., 4, 4) transforms from (..., 3, 3) rotations (default identity) and (..., 3) translations in metres
    (default 0); (4, 4) for one of each."""
    batch = np.broadcast_shapes(np.shape(rotation)[:-2] if rotation is not None else (),
                                np.shape(translation)[:-1] if translation is not None else ())
    T = np.tile(np.eye(4), batch + (1, 1))
    if rotation is not None:
        T[..., :3, :3] = rotation
    if translation is not None:
        T[..., :3, 3] = translation
    return T


def se3_from_quat(quat: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """(..., 4, 4) transforms from (..., 4) quaternions (x, y, z, w) and (..., 3) translations in metres."""
    return se3(quat_to_rotation(quat), np.asarray(translation, dtype=np.float64))


def yaw_to_rotation(yaw: float) -> np.ndarray:
    """(3, 3) rotation about +z by ``yaw`` radians."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def invert_se3(T: np.ndarray) -> np.ndarray:
    """Inverse of a (..., 4, 4) rigid transform, using R^T instead of a general matrix inverse."""
    T = np.asarray(T, dtype=np.float64)
    inv = np.zeros_like(T)
    rot_t = np.swapaxes(T[..., :3, :3], -1, -2)
    inv[..., :3, :3] = rot_t
    inv[..., :3, 3] = -np.einsum("...ij,...j->...i", rot_t, T[..., :3, 3])
    inv[..., 3, 3] = 1.0
    return inv


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) transform to (N, 3+) points; columns past xyz (intensity, ...) are carried through unchanged."""
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] < 3:
        raise ValueError(f"points must be (N, >=3), got shape {pts.shape}")
    out = pts.copy()
    out[:, :3] = pts[:, :3] @ T[:3, :3].T.astype(pts.dtype, copy=False) + T[:3, 3].astype(pts.dtype, copy=False)
    return out


def project_points(K: np.ndarray, T_cam_from_points: np.ndarray, points: np.ndarray,
                   min_depth: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """Project 3D points through a pinhole camera.

    Args:
        K: (3, 3) intrinsic matrix of the (rectified) image.
        T_cam_from_points: (4, 4) transform from the points' frame to the camera optical frame (z forward,
            x right, y down).
        points: (N, 3+) points in metres.
        min_depth: points closer than this (or behind the camera) are marked invalid.

    Returns:
        uv: (N, 2) float64 pixel coordinates (u right, v down); rows of invalid points are NaN.
        depth: (N,) depth along the optical axis in metres (may be <= 0 for points behind the camera).
    """
    cam = transform_points(T_cam_from_points, np.asarray(points, dtype=np.float64)[:, :3])
    depth = cam[:, 2]
    valid = depth > min_depth
    uv = np.full((len(cam), 2), np.nan)
    pix = cam[valid] @ np.asarray(K, dtype=np.float64).T
    uv[valid] = pix[:, :2] / pix[:, 2:3]
    return uv, depth


def points_in_boxes(points: np.ndarray, T_frame_boxes: np.ndarray, sizes: np.ndarray, *,
                    margin: float = 0.0) -> np.ndarray:
    """Which oriented 3D box each point lies in.

    Args:
        points: (N, 3+) points in metres, in the boxes' frame.
        T_frame_boxes: (M, 4, 4) box centre poses (box x along its length, z up).
        sizes: (M, 3) length, width, height in metres.
        margin: a box also owns the points up to this far outside its sides and top [m], but none within this
            of its bottom face's height: range noise puts about half of an object's surface returns just outside
            its exact box, while the ground around the object stays the ground.

    Returns:
        (N,) int64 index of the containing box, -1 for none; a point in overlapping boxes takes the first.
    """
    pts = np.asarray(points, dtype=np.float64)[:, :3]
    T = np.asarray(T_frame_boxes, dtype=np.float64).reshape(-1, 4, 4)
    half = 0.5 * np.asarray(sizes, dtype=np.float64).reshape(-1, 3)
    if len(T) != len(half):
        raise ValueError(f"got {len(T)} box poses but {len(half)} box sizes")
    if not margin >= 0:
        raise ValueError(f"margin must be >= 0 m, got {margin}")
    owner = np.full(len(pts), -1, dtype=np.int64)
    if len(T) == 0 or len(pts) == 0:
        return owner
    # Bounding-circle candidates from a k-d tree first, so the exact test runs only on candidate (point, box) pairs.
    radius = np.linalg.norm(half[:, :2] + margin, axis=1)
    hits = cKDTree(pts[:, :2]).query_ball_point(T[:, :2, 3], radius)
    pi = np.concatenate([np.asarray(h, dtype=np.int64) for h in hits])
    bi = np.repeat(np.arange(len(T)), [len(h) for h in hits])
    local = np.einsum("pji,pj->pi", T[bi, :3, :3], pts[pi] - T[bi, :3, 3])
    inside = np.all(np.abs(local) <= half[bi], axis=1)
    if margin > 0:
        hz = half[bi, 2]
        inside |= (np.all(np.abs(local[:, :2]) <= half[bi, :2] + margin, axis=1)
                   & (local[:, 2] >= margin - hz) & (local[:, 2] <= hz + margin))
    pi, bi = pi[inside], bi[inside]
    # Reverse order so that, for a point in several boxes, the lowest box index is written last and wins.
    order = np.argsort(-bi, kind="stable")
    owner[pi[order]] = bi[order]
    return owner
