"""Analytic geometry of upright oriented boxes: corners and ray/box (slab) intersection, vectorised over ray-box
pairs."""

from __future__ import annotations

import numpy as np

from selfsup_motion_ros.sim.world import Boxes

# Corner signs (x, y, z) of the unit box; faces as corner quadruples ordered counter-clockwise seen from outside.
CORNER_SIGNS = np.array([[sx, sy, sz] for sz in (-1, 1) for sy in (-1, 1) for sx in (-1, 1)], dtype=np.float64)
FACES = np.array([
    [0, 2, 6, 4],  # -x
    [1, 5, 7, 3],  # +x
    [0, 4, 5, 1],  # -y
    [2, 3, 7, 6],  # +y
    [0, 1, 3, 2],  # -z (bottom)
    [4, 6, 7, 5],  # +z (top)
])
FACE_NORMALS = np.array([[-1, 0, 0], [1, 0, 0], [0, -1, 0], [0, 1, 0], [0, 0, -1], [0, 0, 1]], dtype=np.float64)


def box_rotations(yaw: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations about +z by yaw (N,) [rad]: box frame -> map."""
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.zeros((len(yaw), 3, 3))
    rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1], rot[:, 2, 2] = c, -s, s, c, 1.0
    return rot


def box_corners(boxes: Boxes) -> np.ndarray:
    """(N, 8, 3) corners in map [m], ordered as CORNER_SIGNS."""
    local = CORNER_SIGNS[None] * (boxes.size[:, None, :] / 2)
    return np.einsum("nij,nkj->nki", box_rotations(boxes.yaw), local) + boxes.centre[:, None, :]


def ray_box_hits(origin_box: np.ndarray, dirs_box: np.ndarray, half: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Slab test of rays against boxes, both given in the box's own frame; arrays are planar (one row per axis),
    so that every operation runs along the P ray-box pairs.

    Args:
        origin_box: (3, P) ray origins in the box frame [m] (outside the box).
        dirs_box: (3, P) unit ray directions in the box frame.
        half: (3, P) half sizes [m].

    Returns:
        t: (P,) distance to the entry point [m], inf where the ray misses (or starts inside);
        axis: (P,) int index (0, 1, 2) of the box axis whose face the ray enters through (the first on ties).
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / dirs_box
        t1 = (-half - origin_box) * inv
        t2 = (half - origin_box) * inv
    near = np.fmin(t1, t2)
    far = np.fmax(t1, t2)
    t_near = np.maximum(np.maximum(near[0], near[1]), near[2])
    axis = np.where(near[0] == t_near, 0, np.where(near[1] == t_near, 1, 2))
    t_far = np.minimum(np.minimum(far[0], far[1]), far[2])
    hit = (t_near <= t_far) & (t_near > 0)
    return np.where(hit, t_near, np.inf), axis
