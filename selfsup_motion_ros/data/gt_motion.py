"""Ground-truth BEV motion from tracked boxes (MotionNet's protocol), shared by evaluation and supervised baselines.

For the current sweep's points in the current ego frame (base_link at the sweep's stamp):

- a point outside every box is world-static, so its displacement in the current ego frame is 0 at every horizon
  (ego motion is compensated by construction: displacements are of world points, expressed in today's ego axes);
- a point inside a box moves by that box's rigid motion from its current pose to its pose at the horizon;
  if the box's instance has no box at a horizon, the point's displacement there is invalid;
- a cell takes the mean displacement of its majority instance (background counts as one instance) when that instance
  holds >= 0.5 of the cell's points, else the cell is invalid.

Horizons are in seconds: positive is future, negative is past (e.g. (0.5, 1.0, -0.5)).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from selfsup_motion_ros.core.bev import GridConfig
from selfsup_motion_ros.core.geometry import invert_se3, quat_to_rotation, rotation_to_quat, se3
from selfsup_motion_ros.core.types import BoxSet, TrackedBox

#: Fraction of a cell's points its majority instance must hold for the cell to be valid (MotionNet).
MAJORITY_FRACTION = 0.5

BACKGROUND = 0


@dataclass
class PointMotion:
    """Ground-truth motion of each point of one sweep.

    Attributes:
        horizons: (K,) horizons in seconds.
        displacement: (K, N, 3) float32 displacement in metres in the current ego frame; 0 where invalid.
        valid: (K, N) bool, False where the point's box has no pose at that horizon.
        instance: (N,) int32, 0 for background, i + 1 for a point inside ``boxes_now.boxes[i]``.
    """

    horizons: tuple[float, ...]
    displacement: np.ndarray
    valid: np.ndarray
    instance: np.ndarray


@dataclass
class GtMotion:
    """Ground-truth BEV motion of one sweep on a ``GridConfig`` grid (rows along +y, columns along +x).

    Attributes:
        horizons: (K,) horizons in seconds.
        displacement: (K, H, W, 2) float32 (dx, dy) in metres of each cell; 0 where not valid.
        valid_per_horizon: (K, H, W) bool: non-empty, majority rule holds, and the majority instance has a pose at
            that horizon.
        valid: (H, W) bool, valid at every horizon.
        non_empty: (H, W) bool, the cell holds >= 1 point of the sweep inside the crop.
        instance: (H, W) int32 majority instance of the cell: -1 empty or no majority, 0 background,
            i + 1 for ``instance_ids[i]``.
        category: (H, W) int32 index into ``categories`` of the majority instance; -1 for empty, no majority or
            background.
        instance_ids: ids of the current boxes, in ``boxes_now`` order.
        categories: sorted distinct categories of the current boxes.
        points: the per-point motion the cells were built from.
    """

    horizons: tuple[float, ...]
    displacement: np.ndarray
    valid_per_horizon: np.ndarray
    valid: np.ndarray
    non_empty: np.ndarray
    instance: np.ndarray
    category: np.ndarray
    instance_ids: tuple[str, ...]
    categories: tuple[str, ...]
    points: PointMotion


def points_in_boxes(points: np.ndarray, T_frame_boxes: np.ndarray, sizes: np.ndarray) -> np.ndarray:
    """Which oriented 3D box each point lies in.

    Args:
        points: (N, 3+) points in metres, in the boxes' frame.
        T_frame_boxes: (M, 4, 4) box centre poses (box x along its length).
        sizes: (M, 3) length, width, height in metres.

    Returns:
        (N,) int64 index of the containing box, -1 for none; a point in overlapping boxes takes the first.
    """
    pts = np.asarray(points, dtype=np.float64)[:, :3]
    T = np.asarray(T_frame_boxes, dtype=np.float64).reshape(-1, 4, 4)
    half = 0.5 * np.asarray(sizes, dtype=np.float64).reshape(-1, 3)
    if len(T) != len(half):
        raise ValueError(f"got {len(T)} box poses but {len(half)} box sizes")
    owner = np.full(len(pts), -1, dtype=np.int64)
    if len(T) == 0 or len(pts) == 0:
        return owner
    # Cheap bounding-circle test first, so the exact test runs only on candidate (point, box) pairs.
    radius = np.linalg.norm(half[:, :2], axis=1)
    centre_xy = T[:, :2, 3]
    dist2 = ((pts[:, None, :2] - centre_xy[None]) ** 2).sum(-1)
    pi, bi = np.nonzero(dist2 <= (radius ** 2)[None])
    local = np.einsum("pji,pj->pi", T[bi, :3, :3], pts[pi] - T[bi, :3, 3])
    inside = np.all(np.abs(local) <= half[bi], axis=1)
    pi, bi = pi[inside], bi[inside]
    # Reverse order so that, for a point in several boxes, the lowest box index is written last and wins.
    order = np.argsort(-bi, kind="stable")
    owner[pi[order]] = bi[order]
    return owner


def box_motion_in_ego(T_map_box_now: np.ndarray, T_map_box_then: np.ndarray,
                      T_ego_now_from_map: np.ndarray) -> np.ndarray:
    """(4, 4) motion of a box's points over a horizon, in the current ego frame.

    A point p (current ego frame) on the box moves to ``T_ego_map @ T_map_box_then @ inv(T_map_box_now) @ T_map_ego @ p``.
    """
    T_map_ego = invert_se3(T_ego_now_from_map)
    return T_ego_now_from_map @ T_map_box_then @ invert_se3(T_map_box_now) @ T_map_ego


def gt_point_motion(points_ego: np.ndarray, boxes_now: BoxSet, boxes_at_horizon: Mapping[float, BoxSet],
                    T_ego_now_from_map: np.ndarray, horizons: Sequence[float]) -> PointMotion:
    """Ground-truth displacement of each point of the current sweep.

    Args:
        points_ego: (N, 3+) points of the current sweep in metres, current ego frame.
        boxes_now: boxes at the sweep's stamp, frame ``map``.
        boxes_at_horizon: horizon [s] -> boxes at stamp + horizon, frame ``map`` (see ``interpolate_boxes``).
        T_ego_now_from_map: (4, 4) inverse of the ego pose at the sweep's stamp.
        horizons: (K,) horizons in seconds, each a key of ``boxes_at_horizon``.

    Returns:
        PointMotion with (K, N, 3) displacements in the current ego frame.
    """
    horizons = tuple(float(h) for h in horizons)
    missing = [h for h in horizons if h not in boxes_at_horizon]
    if missing:
        raise ValueError(f"no boxes for horizon(s) {missing} s; boxes_at_horizon has {sorted(boxes_at_horizon)}")
    for box_set in (boxes_now, *boxes_at_horizon.values()):
        if box_set.frame_id != boxes_now.frame_id:
            raise ValueError(f"box sets must share one frame, got {box_set.frame_id!r} and {boxes_now.frame_id!r}")
    pts = np.asarray(points_ego, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] < 3:
        raise ValueError(f"points_ego must be (N, >=3), got shape {pts.shape}")
    boxes = boxes_now.boxes
    T_ego_boxes = np.array([T_ego_now_from_map @ b.T_frame_box for b in boxes]).reshape(-1, 4, 4)
    sizes = np.array([b.size for b in boxes], dtype=np.float64).reshape(-1, 3)
    owner = points_in_boxes(pts, T_ego_boxes, sizes)

    n, k = len(pts), len(horizons)
    displacement = np.zeros((k, n, 3), dtype=np.float64)
    valid = np.ones((k, n), dtype=bool)
    for hi, horizon in enumerate(horizons):
        then = {b.instance_id: b for b in boxes_at_horizon[horizon].boxes}
        for bi, box in enumerate(boxes):
            sel = owner == bi
            if not sel.any():
                continue
            if box.instance_id not in then:
                valid[hi, sel] = False
                continue
            T_motion = box_motion_in_ego(box.T_frame_box, then[box.instance_id].T_frame_box, T_ego_now_from_map)
            moved = pts[sel, :3] @ T_motion[:3, :3].T + T_motion[:3, 3]
            displacement[hi, sel] = moved - pts[sel, :3]
    return PointMotion(horizons=horizons, displacement=displacement.astype(np.float32), valid=valid,
                       instance=(owner + 1).astype(np.int32))


def gt_bev_motion(points_ego: np.ndarray, boxes_now: BoxSet, boxes_at_horizon: Mapping[float, BoxSet],
                  T_ego_now_from_map: np.ndarray, grid: GridConfig,
                  horizons: Sequence[float] = (0.5, 1.0, -0.5)) -> GtMotion:
    """Ground-truth BEV motion of one sweep (MotionNet's majority rule).

    Args:
        points_ego: (N, 3+) points of the current sweep in metres, current ego frame; points outside the grid's
            x/y/z crop are ignored.
        boxes_now: boxes at the sweep's stamp, frame ``map``.
        boxes_at_horizon: horizon [s] -> boxes at stamp + horizon, frame ``map``.
        T_ego_now_from_map: (4, 4) inverse of the ego pose at the sweep's stamp.
        grid: the BEV grid.
        horizons: (K,) horizons in seconds.

    Returns:
        GtMotion with (K, H, W, 2) cell displacements and validity masks.
    """
    point_motion = gt_point_motion(points_ego, boxes_now, boxes_at_horizon, T_ego_now_from_map, horizons)
    pts = np.asarray(points_ego, dtype=np.float64)
    in_crop = grid.in_crop(pts)
    cell = grid.linear_cell_of(pts)
    keep = in_crop & (cell >= 0)
    return _rasterise(point_motion, cell[keep], keep, boxes_now, grid)


def _rasterise(motion: PointMotion, cell: np.ndarray, keep: np.ndarray, boxes_now: BoxSet,
               grid: GridConfig) -> GtMotion:
    """Cells from per-point motion; ``cell``: (P,) linear cells of the kept points, ``keep``: (N,) bool."""
    n_cells = grid.height * grid.width
    k = len(motion.horizons)
    label = motion.instance[keep].astype(np.int64)
    n_labels = len(boxes_now.boxes) + 1
    cell_points = np.bincount(cell, minlength=n_cells)
    pair = cell * n_labels + label
    pair_ids, pair_counts = np.unique(pair, return_counts=True)
    pair_cell = pair_ids // n_labels
    # Per cell, the pair with the largest count: sort by (cell, count) and take each cell's last entry.
    order = np.lexsort((pair_counts, pair_cell))
    last = np.r_[pair_cell[order][1:] != pair_cell[order][:-1], True]
    top = order[last]
    major_cell = pair_cell[top]
    major_label = pair_ids[top] % n_labels
    holds = pair_counts[top] >= MAJORITY_FRACTION * cell_points[major_cell]

    instance = np.full(n_cells, -1, dtype=np.int32)
    instance[major_cell[holds]] = major_label[holds]
    in_major = instance[cell] == label
    sums = np.zeros((k, n_cells, 2))
    point_valid = motion.valid[:, keep]
    for hi in range(k):
        disp = motion.displacement[hi, keep, :2].astype(np.float64)
        sums[hi, :, 0] = np.bincount(cell[in_major], weights=disp[in_major, 0], minlength=n_cells)
        sums[hi, :, 1] = np.bincount(cell[in_major], weights=disp[in_major, 1], minlength=n_cells)
    major_count = np.bincount(cell[in_major], minlength=n_cells)
    invalid_count = np.stack([np.bincount(cell[in_major & ~point_valid[hi]], minlength=n_cells) for hi in range(k)])
    valid_k = (instance >= 0)[None] & (invalid_count == 0)
    displacement = np.where(valid_k[..., None], sums / np.maximum(major_count, 1)[None, :, None], 0.0)

    categories = tuple(sorted({b.category for b in boxes_now.boxes}))
    box_category = np.array([-1] + [categories.index(b.category) for b in boxes_now.boxes], dtype=np.int32)
    category = np.where(instance > 0, box_category[np.maximum(instance, 0)], -1).astype(np.int32)
    shape = grid.shape
    return GtMotion(
        horizons=motion.horizons,
        displacement=displacement.reshape(k, *shape, 2).astype(np.float32),
        valid_per_horizon=valid_k.reshape(k, *shape),
        valid=valid_k.all(axis=0).reshape(shape),
        non_empty=(cell_points > 0).reshape(shape),
        instance=instance.reshape(shape),
        category=category.reshape(shape),
        instance_ids=tuple(b.instance_id for b in boxes_now.boxes),
        categories=categories,
        points=motion,
    )


def _slerp(q0: np.ndarray, q1: np.ndarray, alpha: float) -> np.ndarray:
    """Spherical interpolation of unit quaternions (x, y, z, w) at fraction ``alpha`` in [0, 1]."""
    dot = float(np.dot(q0, q1))
    if dot < 0.0:  # take the short way round
        q1, dot = -q1, -dot
    if dot > 0.9995:  # nearly parallel: linear interpolation is exact enough and avoids dividing by sin ~ 0
        q = q0 + alpha * (q1 - q0)
        return q / np.linalg.norm(q)
    theta = np.arccos(dot)
    return (np.sin((1.0 - alpha) * theta) * q0 + np.sin(alpha * theta) * q1) / np.sin(theta)


def _interpolate_box(before: TrackedBox, after: TrackedBox, alpha: float) -> TrackedBox:
    q = _slerp(rotation_to_quat(before.T_frame_box[:3, :3]), rotation_to_quat(after.T_frame_box[:3, :3]), alpha)
    t = (1.0 - alpha) * before.T_frame_box[:3, 3] + alpha * after.T_frame_box[:3, 3]
    return TrackedBox(
        instance_id=before.instance_id,
        category=before.category,
        T_frame_box=se3(quat_to_rotation(q), t),
        size=(1.0 - alpha) * np.asarray(before.size, dtype=np.float64) + alpha * np.asarray(after.size),
        velocity=(1.0 - alpha) * np.asarray(before.velocity, dtype=np.float64) + alpha * np.asarray(after.velocity),
    )


def interpolate_boxes(box_sets: Sequence[BoxSet], stamp_ns: int, *, tolerance_ns: int = 1_000_000) -> BoxSet:
    """Boxes at ``stamp_ns`` from box sets sorted by stamp: the set itself within ``tolerance_ns``, else each
    instance present in both neighbouring sets interpolated (linear translation, slerp rotation); instances in only
    one of them are left out.

    Raises:
        ValueError: if ``stamp_ns`` is outside the sets' time span (by more than ``tolerance_ns``) or they are empty.
    """
    if not box_sets:
        raise ValueError("interpolate_boxes needs at least one box set, got none")
    stamps = np.array([b.stamp_ns for b in box_sets], dtype=np.int64)
    if np.any(np.diff(stamps) <= 0):
        raise ValueError(f"box sets must be sorted by strictly increasing stamp, got {stamps.tolist()}")
    nearest = int(np.argmin(np.abs(stamps - stamp_ns)))
    if abs(int(stamps[nearest]) - stamp_ns) <= tolerance_ns:
        found = box_sets[nearest]
        return BoxSet(stamp_ns=stamp_ns, frame_id=found.frame_id, boxes=list(found.boxes))
    if stamp_ns < stamps[0] or stamp_ns > stamps[-1]:
        raise ValueError(f"stamp {stamp_ns} ns is outside the box sets' span [{stamps[0]}, {stamps[-1]}] ns")
    i = int(np.searchsorted(stamps, stamp_ns))
    before, after = box_sets[i - 1], box_sets[i]
    alpha = (stamp_ns - before.stamp_ns) / (after.stamp_ns - before.stamp_ns)
    later = {b.instance_id: b for b in after.boxes}
    boxes = [_interpolate_box(b, later[b.instance_id], alpha) for b in before.boxes if b.instance_id in later]
    return BoxSet(stamp_ns=stamp_ns, frame_id=before.frame_id, boxes=boxes)
