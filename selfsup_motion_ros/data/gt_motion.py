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
from selfsup_motion_ros.core.geometry import invert_se3, points_in_boxes
from selfsup_motion_ros.core.pose_buffer import PoseBuffer
from selfsup_motion_ros.core.types import BoxSet, NS_PER_S, TrackedBox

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


def box_motion_in_ego(T_map_box_now: np.ndarray, T_map_box_then: np.ndarray,
                      T_ego_now_from_map: np.ndarray) -> np.ndarray:
    """(4, 4) motion of a box's points over a horizon, in the current ego frame.

    A point p (current ego frame) on the box moves to
    ``T_ego_map @ T_map_box_then @ inv(T_map_box_now) @ T_map_ego @ p``.
    """
    T_map_ego = invert_se3(T_ego_now_from_map)
    return T_ego_now_from_map @ T_map_box_then @ invert_se3(T_map_box_now) @ T_map_ego


def gt_point_motion(points_ego: np.ndarray, boxes_now: BoxSet, boxes_at_horizon: Mapping[float, BoxSet],
                    T_ego_now_from_map: np.ndarray, horizons: Sequence[float], *, box_margin: float) -> PointMotion:
    """Ground-truth displacement of each point of the current sweep.

    Args:
        points_ego: (N, 3+) points of the current sweep in metres, current ego frame.
        boxes_now: boxes at the sweep's stamp, frame ``map``.
        boxes_at_horizon: horizon [s] -> boxes at stamp + horizon, frame ``map`` (see ``interpolate_boxes``).
        T_ego_now_from_map: (4, 4) inverse of the ego pose at the sweep's stamp.
        horizons: (K,) horizons in seconds, each a key of ``boxes_at_horizon``.
        box_margin: a box owns the points this close outside it (``points_in_boxes``, ``eval.box_margin_m``) [m].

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
    owner = points_in_boxes(pts, T_ego_boxes, sizes, margin=box_margin)

    n, k = len(pts), len(horizons)
    displacement = np.zeros((k, n, 3), dtype=np.float64)
    valid = np.ones((k, n), dtype=bool)
    # Points of box i are by_box[starts[i]:starts[i + 1]] (grouped once instead of a mask per box and horizon).
    by_box = np.argsort(owner, kind="stable")
    starts = np.searchsorted(owner[by_box], np.arange(len(boxes) + 1))
    for hi, horizon in enumerate(horizons):
        then = {b.instance_id: b for b in boxes_at_horizon[horizon].boxes}
        for bi, box in enumerate(boxes):
            sel = by_box[starts[bi]:starts[bi + 1]]
            if not len(sel):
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
                  horizons: Sequence[float] = (0.5, 1.0, -0.5), *, box_margin: float) -> GtMotion:
    """Ground-truth BEV motion of one sweep (MotionNet's majority rule).

    Args:
        points_ego: (N, 3+) points of the current sweep in metres, current ego frame; points outside the grid's
            x/y/z crop are ignored.
        boxes_now: boxes at the sweep's stamp, frame ``map``.
        boxes_at_horizon: horizon [s] -> boxes at stamp + horizon, frame ``map``.
        T_ego_now_from_map: (4, 4) inverse of the ego pose at the sweep's stamp.
        grid: the BEV grid.
        horizons: (K,) horizons in seconds.
        box_margin: a box owns the points this close outside it (``points_in_boxes``, ``eval.box_margin_m``) [m].

    Returns:
        GtMotion with (K, H, W, 2) cell displacements and validity masks.
    """
    point_motion = gt_point_motion(points_ego, boxes_now, boxes_at_horizon, T_ego_now_from_map, horizons,
                                   box_margin=box_margin)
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


def _interpolate_box(before: TrackedBox, after: TrackedBox, stamps: tuple[int, int, int]) -> TrackedBox:
    """The box between ``before`` (at stamps[0]) and ``after`` (at stamps[2]) at stamps[1], interpolated like TF:
    translation linearly, rotation by slerp (through the core's PoseBuffer); size and velocity linearly."""
    t0, t, t1 = stamps
    buffer = PoseBuffer(history_s=max(1.0, 2.0 * (t1 - t0) / NS_PER_S))
    buffer.add("map", "box", t0, before.T_frame_box)
    buffer.add("map", "box", t1, after.T_frame_box)
    alpha = (t - t0) / (t1 - t0)
    return TrackedBox(
        instance_id=before.instance_id,
        category=before.category,
        T_frame_box=buffer.lookup("map", "box", t),
        size=(1.0 - alpha) * np.asarray(before.size, dtype=np.float64) + alpha * np.asarray(after.size),
        velocity=(1.0 - alpha) * np.asarray(before.velocity, dtype=np.float64) + alpha * np.asarray(after.velocity),
    )


def unique_box_sets(box_sets: Sequence[BoxSet]) -> list[BoxSet]:
    """The box sets in stamp order, one per stamp (the last of those given for it): a looped or re-recorded bag
    can hold a stamp's boxes twice."""
    return sorted({b.stamp_ns: b for b in box_sets}.values(), key=lambda b: b.stamp_ns)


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
    later = {b.instance_id: b for b in after.boxes}
    stamps = (before.stamp_ns, int(stamp_ns), after.stamp_ns)
    boxes = [_interpolate_box(b, later[b.instance_id], stamps) for b in before.boxes if b.instance_id in later]
    return BoxSet(stamp_ns=stamp_ns, frame_id=before.frame_id, boxes=boxes)


def boxes_at_horizons(box_sets: Sequence[BoxSet], stamp_ns: int, horizons: Sequence[float], *,
                      tolerance_ns: int = 1_000_000) -> dict[float, BoxSet]:
    """Horizon [s] -> boxes at ``stamp_ns`` + horizon (``interpolate_boxes``), ready for ``gt_bev_motion``.

    Raises:
        ValueError: if a horizon's stamp is outside the box sets' span (e.g. the last second of a scene).
    """
    return {float(h): interpolate_boxes(box_sets, stamp_ns + int(round(h * NS_PER_S)), tolerance_ns=tolerance_ns)
            for h in horizons}
