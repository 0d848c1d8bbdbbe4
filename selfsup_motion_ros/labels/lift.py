"""The 2D -> 3D lift of the supplement ("Pseudo Static/Dynamic Mask Generation"): dynamic optical flow to scene flow.

With vertical motion zero, a point p = (x, y, z) whose pixel (u, v) moves to (u', v') = (u, v) + f2D ends at
(x', y', z) with w' (u', v', 1)^T = P (x', y', z, 1)^T, P the (3, 4) projection. Collecting the known z:

    (u', v', 1)^T ~ T_new (x', y', 1)^T,   T_new = [P[:, 0] | P[:, 1] | P[:, 2] z + P[:, 3]]   (3x3, per point)

so (x', y') = (T_new^-1 b)[:2] / (T_new^-1 b)[2] with b = (u', v', 1). T_new^-1 = adj(T_new) / det and the det cancels
in that ratio, so the solve uses the adjugate (rows c1 x c2, c2 x c0, c0 x c1 of the columns c0, c1, c2), which stays
finite when T_new is singular and is vectorised over all points. f3D = (x' - x, y' - y, 0).
"""

from __future__ import annotations

import numpy as np


def lift_flow(points: np.ndarray, projection: np.ndarray, uv_end: np.ndarray) -> np.ndarray:
    """Scene flow of each point that explains its pixel moving to ``uv_end`` on its own horizontal plane.

    Args:
        points: (N, 3+) points [m] in the frame ``projection`` maps from (z up).
        projection: (3, 4) projection matrix K [R | t] into the image.
        uv_end: (N, 2) end pixel (u', v') of each point's dynamic flow [px].

    Returns:
        (N, 3) float64 f3D [m] (z component 0). Rows are +inf where the end pixel's ray never meets the point's
        horizontal plane in front of the camera (the motion it implies is unbounded), NaN where ``uv_end`` is NaN.
    """
    P = np.asarray(projection, dtype=np.float64)
    if P.shape != (3, 4):
        raise ValueError(f"projection must be (3, 4), got {P.shape}")
    if points.ndim != 2 or points.shape[1] < 3 or uv_end.shape != (len(points), 2):
        raise ValueError(f"points must be (N, >=3) and uv_end (N, 2), got {points.shape} and {uv_end.shape}")
    xyz = np.asarray(points[:, :3], dtype=np.float64)
    c0, c1 = P[:, 0], P[:, 1]
    c2 = xyz[:, 2:3] * P[:, 2] + P[:, 3]                       # (N, 3) third column of T_new per point
    b = np.concatenate([uv_end, np.ones((len(xyz), 1))], axis=1)
    row0 = np.cross(c1, c2)                                    # adjugate rows
    row1 = np.cross(c2, c0)
    row2 = np.cross(c0, c1)
    q0 = np.einsum("ij,ij->i", row0, b)
    q1 = np.einsum("ij,ij->i", row1, b)
    q2 = b @ row2
    det = c2 @ row2
    with np.errstate(divide="ignore", invalid="ignore"):
        x_end, y_end = q0 / q2, q1 / q2
        # 1 / w' = q2 / det must be > 0: the plane point lies in front of the camera.
        in_front = q2 * det > 0
    f3d = np.zeros((len(xyz), 3))
    f3d[:, 0] = x_end - xyz[:, 0]
    f3d[:, 1] = y_end - xyz[:, 1]
    finite_end = np.all(np.isfinite(uv_end), axis=1)
    f3d[finite_end & ~in_front, :2] = np.inf
    f3d[~finite_end] = np.nan
    return f3d


def lift_jacobian(points: np.ndarray, projection: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(N, 2, 2) Jacobian d(x', y') / d(u', v') [m/px] of the lift at pixels ``uv`` (N, 2) of (N, 3+) points [m].

    Near the camera's height a point's horizontal plane images to a line and the Jacobian grows without bound along
    the viewing direction (depth), while it stays small across it. Degenerate entries are set to 1e9.
    """
    P = np.asarray(projection, dtype=np.float64)
    xyz = np.asarray(points[:, :3], dtype=np.float64)
    c0, c1 = P[:, 0], P[:, 1]
    c2 = xyz[:, 2:3] * P[:, 2] + P[:, 3]
    rows = [np.cross(c1, c2), np.cross(c2, c0), np.broadcast_to(np.cross(c0, c1), c2.shape)]
    b = np.concatenate([uv, np.ones((len(xyz), 1))], axis=1)
    q = [np.einsum("ij,ij->i", r, b) for r in rows]
    with np.errstate(divide="ignore", invalid="ignore"):
        # x = q0 / q2, y = q1 / q2 with dq_k / du = rows[k][:, 0], dq_k / dv = rows[k][:, 1]
        jac = np.stack([np.stack([(rows[k][:, j] * q[2] - rows[2][:, j] * q[k]) / q[2] ** 2 for j in (0, 1)], -1)
                        for k in (0, 1)], axis=1)
    return np.where(np.isfinite(jac), np.clip(jac, -1e9, 1e9), 1e9)


def reliable_lift_norm(jacobian: np.ndarray, f2d: np.ndarray, *, flow_noise: float,
                       limit: float) -> tuple[np.ndarray, np.ndarray]:
    """Norm [m] of the linearised lift J f2D keeping only the directions a ``flow_noise`` [px] error cannot push
    past ``limit`` [m] (a truncated SVD of each (2, 2) J): the well-conditioned sideways motion of a far object
    still counts, its noise-dominated depth motion does not.

    Returns:
        norm: (N,) [m]; well_posed: (N,) bool, no direction was dropped (the exact lift can be trusted).
    """
    jtj = np.einsum("nki,nkj->nij", jacobian, jacobian)
    lam, vec = np.linalg.eigh(jtj)                    # lam (N, 2) = squared singular values, vec columns
    comp = np.einsum("nij,ni->nj", vec, np.nan_to_num(f2d))
    kept = flow_noise ** 2 * lam < limit ** 2
    norm = np.sqrt(np.sum(np.where(kept, lam * comp ** 2, 0.0), axis=1))
    return norm, np.all(kept, axis=1)
