"""Cluster registration: a motion pseudo label for the dynamic points of a window, found by exhaustive search.

The masked Chamfer loss compares each moved dynamic point with its nearest dynamic neighbour in the next frames; its
gradient only sees neighbours within reach (the clip distance), so from zero flow it cannot find an object that
moved farther than that in one frame step, and in 0.5 s a car moves 5-10 m (docs/results.md, "The loss's own
optimum"). This module solves the same matching globally for rigid clusters instead: the frame-0 dynamic points
are grouped into BEV clusters (8-connected dynamic cells), and each cluster's one-step translation is the one that,
under constant velocity, lays the cluster best onto the dynamic points of every loss frame (t = -1, +1, +2 steps),
scored by the symmetric clipped Chamfer distance of cells to that frame's dynamic points, searched over every cell
shift within the maximum speed and refined to sub-cell by a parabola. No ground truth is used: only the window's points and
its pseudo-dynamic mask.

A cluster gets no label (NaN) when it is too small to register, when its best fit is poor, or when the best fit is
not clearly better than a fit elsewhere (ambiguous), so the loss only pulls where the match is clear.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from scipy import ndimage

from selfsup_motion_ros.model.config import RegistrationConfig


def _cells(points: np.ndarray, origin: np.ndarray, shape: tuple[int, int], cell_m: float
           ) -> tuple[np.ndarray, np.ndarray]:
    """(N, 2) int rows, cols of (N, 2+) points and (N,) bool inside the image."""
    rc = np.floor((points[:, [1, 0]] - origin) / cell_m).astype(np.int64)
    inside = (rc[:, 0] >= 0) & (rc[:, 0] < shape[0]) & (rc[:, 1] >= 0) & (rc[:, 1] < shape[1])
    return rc, inside


def _distance_map(points: np.ndarray, origin: np.ndarray, shape: tuple[int, int], cfg: RegistrationConfig
                  ) -> np.ndarray:
    """(H, W) float32 distance [m] from each cell to the nearest occupied cell, clipped at ``clip_m``."""
    rc, inside = _cells(points, origin, shape, cfg.cell_m)
    free = np.ones(shape, bool)
    free[rc[inside, 0], rc[inside, 1]] = False
    if free.all():
        return np.full(shape, cfg.clip_m, np.float32)
    return np.minimum(ndimage.distance_transform_edt(free, sampling=cfg.cell_m), cfg.clip_m).astype(np.float32)


def _parabola_offset(minus: float, centre: float, plus: float) -> float:
    """Sub-cell offset in [-0.5, 0.5] of the vertex of the parabola through three scores."""
    curvature = minus - 2.0 * centre + plus
    if curvature <= 1e-9:
        return 0.0
    return float(np.clip(0.5 * (minus - plus) / curvature, -0.5, 0.5))


def _backward_score(patch: np.ndarray, patch_origin: np.ndarray, occupied: Mapping[int, np.ndarray],
                    shifts: np.ndarray, reach: int, clip_m: float) -> np.ndarray:
    """(S,) mean over frames of the mean clipped distance from the dynamic cells of frame t that fall in the
    cluster's distance patch moved by t x shift, to the cluster; ``clip_m`` where none falls in it.

    Each shift's sum is the patch times the frame's occupancy under it, taken at the searched shifts only: one
    gather of (S, h, w) occupancy windows and one product. Correlating every offset of the region by FFT instead
    (``scipy.signal.correlate``, its per-call overhead large on these small patches) took twice as long, and the
    whole registration of 40 prepared windows 1.1-1.2x as long.

    Args:
        patch: (h, w) clipped distance [m] to the cluster's cells; patch_origin: (2,) its first cell (row, col).
        occupied: frame t -> (H, W) bool dynamic cells. shifts: (S, 2) one-step shifts in cells, |shift| <= reach.
    """
    score = np.zeros(len(shifts), np.float32)
    h, w = patch.shape
    weights = patch.astype(np.float32).ravel()
    for t, image in occupied.items():
        span = reach * abs(t)
        r0, c0 = patch_origin - span
        region = image[r0:r0 + h + 2 * span, c0:c0 + w + 2 * span]
        under = np.lib.stride_tricks.sliding_window_view(region, (h, w))[t * shifts[:, 0] + span,
                                                                          t * shifts[:, 1] + span]
        under = under.reshape(len(shifts), h * w).astype(np.float32)
        sums, counts = under @ weights, under.sum(axis=1)
        score += np.where(counts > 0, sums / np.maximum(counts, 1), clip_m)
    return score / len(occupied)


def register_clusters(points: np.ndarray, dynamic: np.ndarray, targets: Mapping[int, tuple[np.ndarray, np.ndarray]],
                      *, frame_interval_s: float, config: RegistrationConfig = RegistrationConfig()) -> np.ndarray:
    """One-step displacement of every frame-0 dynamic point, from its cluster's registration.

    Each cluster's score of a shift is the symmetric clipped Chamfer of cells, averaged over the frames: the mean
    distance from the moved cluster's cells to the frame's dynamic cells, plus the mean distance from the frame's
    dynamic cells near the moved cluster to it (one direction alone lets a long object slide along itself). The
    first is a lookup in each frame's distance map, the second a correlation of the frame's dynamic cells with the
    cluster's own distance patch; both are searched over every shift.

    Args:
        points: (N, 3+) frame-0 points [m] in the window's current ego frame; dynamic: (N,) bool pseudo-dynamic.
        targets: frame offset t (non-zero steps, e.g. -1, 1, 2) -> ((M_t, 3+) points [m], (M_t,) bool dynamic).
        frame_interval_s: one frame step [s] (the search reaches ``max_speed_mps`` x this per step).

    Returns:
        (N, 2) float32 displacement (x, y) [m] per frame step; NaN for static points and unlabelled clusters.
    """
    points = np.asarray(points)
    dynamic = np.asarray(dynamic, bool)
    if points.ndim != 2 or points.shape[1] < 2 or dynamic.shape != (len(points),):
        raise ValueError(f"points must be (N, >=2) and dynamic (N,), got {points.shape} and {dynamic.shape}")
    if not frame_interval_s > 0:
        raise ValueError(f"frame_interval_s must be > 0 s, got {frame_interval_s}")
    out = np.full((len(points), 2), np.nan, np.float32)
    frames = [t for t in sorted(targets) if t != 0 and np.asarray(targets[t][1], bool).any()]
    if not dynamic.any() or not frames:
        return out
    cfg = config
    reach = int(np.ceil(cfg.max_speed_mps * frame_interval_s / cfg.cell_m))
    steps = max(abs(t) for t in frames)
    moving = {t: np.asarray(targets[t][0])[np.asarray(targets[t][1], bool), :2] for t in frames}
    # One image covering every dynamic point of the window, padded by the farthest shift so no lookup leaves it.
    every = np.concatenate([points[dynamic, :2], *moving.values()])
    border = int(np.ceil(cfg.clip_m / cfg.cell_m))
    pad = (reach * steps + border + 1) * cfg.cell_m
    origin = every.min(axis=0)[[1, 0]] - pad
    shape = tuple(int(v) for v in np.ceil((every.max(axis=0)[[1, 0]] + pad - origin) / cfg.cell_m) + 1)
    distance = {t: _distance_map(moving[t], origin, shape, cfg) for t in frames}
    occupied_at = {}
    for t in frames:
        cells, inside = _cells(moving[t], origin, shape, cfg.cell_m)
        occupied_at[t] = np.zeros(shape, bool)
        occupied_at[t][cells[inside, 0], cells[inside, 1]] = True
    rc, _ = _cells(points, origin, shape, cfg.cell_m)
    occupied = np.zeros(shape, bool)
    occupied[rc[dynamic, 0], rc[dynamic, 1]] = True
    labels, _ = ndimage.label(occupied, structure=np.ones((3, 3), bool))
    point_cluster = np.zeros(len(points), np.int64)  # static points may lie outside the dynamic points' image
    point_cluster[dynamic] = labels[rc[dynamic, 0], rc[dynamic, 1]]
    offsets = np.arange(-reach, reach + 1)
    shifts = np.stack([a.ravel() for a in np.meshgrid(offsets, offsets, indexing="ij")], axis=1)
    for cluster, slices in enumerate(ndimage.find_objects(labels), start=1):
        cell_r, cell_c = np.nonzero(labels[slices] == cluster)
        if len(cell_r) < cfg.min_cells:
            continue
        cell_r, cell_c = cell_r + slices[0].start, cell_c + slices[1].start
        forward = np.zeros(len(shifts), np.float32)
        for t in frames:
            forward += distance[t][cell_r[None, :] + t * shifts[:, None, 0],
                                   cell_c[None, :] + t * shifts[:, None, 1]].mean(axis=1)
        forward /= len(frames)
        # The cluster's own clipped distance patch, for the backward direction.
        patch_origin = np.array([cell_r.min() - border, cell_c.min() - border])
        footprint = np.ones((cell_r.max() - cell_r.min() + 1 + 2 * border, cell_c.max() - cell_c.min() + 1 + 2 * border),
                            bool)
        footprint[cell_r - patch_origin[0], cell_c - patch_origin[1]] = False
        patch = np.minimum(ndimage.distance_transform_edt(footprint, sampling=cfg.cell_m), cfg.clip_m)
        total = forward + _backward_score(patch, patch_origin, occupied_at, shifts, reach, cfg.clip_m)
        best = int(np.argmin(total))
        far = (np.abs(shifts[:, 0] - shifts[best, 0]) > 2) | (np.abs(shifts[:, 1] - shifts[best, 1]) > 2)
        if total[best] > 2 * cfg.accept_m or (far.any() and total[best] > cfg.margin * total[far].min()):
            continue
        offset = []
        for axis in (0, 1):
            around = []
            for delta in (-1, 1):
                neighbour = shifts[best].copy()
                neighbour[axis] += delta
                k = (neighbour[0] + reach) * len(offsets) + neighbour[1] + reach
                inside = abs(neighbour[axis]) <= reach
                around.append(float(total[k]) if inside else np.inf)
            offset.append(_parabola_offset(around[0], float(total[best]), around[1])
                          if np.isfinite(around).all() else 0.0)
        out[point_cluster == cluster] = ((shifts[best, 1] + offset[1]) * cfg.cell_m,
                                         (shifts[best, 0] + offset[0]) * cfg.cell_m)
    return out

