"""Label quality against ground-truth boxes (simulated bags): static/dynamic precision and recall on points, piece
purity and pieces per moving object.

A point is "moving" if it lies inside a ground-truth box whose speed exceeds a small threshold; its instance is that
box's id (points outside every box belong to the background, instance "").
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from selfsup_motion_ros.core.geometry import points_in_boxes, transform_points
from selfsup_motion_ros.core.types import BoxSet
from selfsup_motion_ros.labels.mask import DYNAMIC, IGNORE, STATIC
from selfsup_motion_ros.labels.pieces import NO_PIECE

BACKGROUND = ""
# Moving recall is also counted by box speed [m/s]: walking and cycling (under 2 m/s, the speed tau3D's 1 m per
# 0.5 s stands for), cycling and slow cars, cars. One share over all hides that a label rule loses the slow ones.
SPEED_BANDS_MPS = (2.0, 5.0)
# Precision and recall are also counted by BEV range from base_link [m]: a rig's far labels can fail where its near
# ones hold (a low LiDAR's far points, a camera's small far objects).
RANGE_BANDS_M = (10.0, 20.0, 32.0)


def band_names(edges: tuple[float, ...], unit: str) -> list[str]:
    """"under a unit", "a-b unit", ..., "over z unit" for the band ``edges``."""
    names = [f"{e:g}" for e in edges]
    return ([f"under {names[0]} {unit}"] + [f"{lo}-{hi} {unit}" for lo, hi in zip(names, names[1:])]
            + [f"over {names[-1]} {unit}"])


def speed_band_names() -> list[str]:
    """Names of the bands of ``SPEED_BANDS_MPS``: "under 2 m/s", "2-5 m/s", "over 5 m/s"."""
    return band_names(SPEED_BANDS_MPS, "m/s")


def range_band_names() -> list[str]:
    """Names of the bands of ``RANGE_BANDS_M``: "under 10 m", "10-20 m", "20-32 m", "over 32 m"."""
    return band_names(RANGE_BANDS_M, "m")


def point_instances(points: np.ndarray, T_map_points: np.ndarray, boxes: BoxSet, *, moving_speed: float = 1.0,
                    margin: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ground truth per point.

    Args:
        points: (N, 3+) points [m] in some frame; T_map_points: (4, 4) that frame's pose in ``boxes.frame_id``.
        moving_speed: boxes faster than this are moving [m/s].
        margin: a box owns the points this close outside it (``points_in_boxes``, ``eval.box_margin_m``) [m].

    Returns:
        instance: (N,) object array of instance ids (BACKGROUND outside every box);
        moving: (N,) bool; speed: (N,) box speed [m/s] (0 outside boxes).
    """
    n = len(points)
    instance = np.full(n, BACKGROUND, dtype=object)
    speed = np.zeros(n)
    if not boxes.boxes:
        return instance, np.zeros(n, dtype=bool), speed
    in_map = transform_points(np.asarray(T_map_points, dtype=np.float64), np.asarray(points[:, :3], np.float64))
    poses = np.stack([b.T_frame_box for b in boxes.boxes])
    sizes = np.stack([np.asarray(b.size, dtype=np.float64) for b in boxes.boxes])
    owner = points_in_boxes(in_map, poses, sizes, margin=margin)
    inside = owner >= 0
    ids = np.array([b.instance_id for b in boxes.boxes], dtype=object)
    box_speed = np.array([float(np.linalg.norm(np.asarray(b.velocity)[:2])) for b in boxes.boxes])
    instance[inside] = ids[owner[inside]]
    speed[inside] = box_speed[owner[inside]]
    return instance, speed > moving_speed, speed


@dataclass
class LabelQuality:
    """Accumulated counts over labelled sweeps; ``summary()`` gives the rates."""

    moving_ignored: int = 0
    # labelled moving points and those labelled dynamic, per band of SPEED_BANDS_MPS (together: all of them)
    band_points: np.ndarray = field(default_factory=lambda: np.zeros(len(SPEED_BANDS_MPS) + 1, np.int64))
    band_dynamic: np.ndarray = field(default_factory=lambda: np.zeros(len(SPEED_BANDS_MPS) + 1, np.int64))
    # per band of RANGE_BANDS_M: points labelled dynamic, those moving; labelled moving points, those dynamic
    range_dynamic: np.ndarray = field(default_factory=lambda: np.zeros(len(RANGE_BANDS_M) + 1, np.int64))
    range_dynamic_correct: np.ndarray = field(default_factory=lambda: np.zeros(len(RANGE_BANDS_M) + 1, np.int64))
    range_moving: np.ndarray = field(default_factory=lambda: np.zeros(len(RANGE_BANDS_M) + 1, np.int64))
    range_moving_found: np.ndarray = field(default_factory=lambda: np.zeros(len(RANGE_BANDS_M) + 1, np.int64))
    static_labelled: int = 0
    static_correct: int = 0
    dynamic_labelled: int = 0
    dynamic_correct: int = 0
    ignored: int = 0
    points: int = 0
    piece_purity: list[float] = field(default_factory=list)
    moving_pieces: int = 0
    moving_objects: int = 0
    moving_objects_with_piece: int = 0
    sweeps: int = 0

    def add(self, mask: np.ndarray, pieces: np.ndarray, instance: np.ndarray, moving: np.ndarray,
            speed: np.ndarray, *, range_m: np.ndarray | None = None) -> None:
        """Count one sweep: (N,) mask, piece ids, instances, moving flags, box speeds [m/s] and, for the counts
        by range, the points' BEV range from base_link [m]."""
        self.sweeps += 1
        self.points += len(mask)
        labelled = mask != IGNORE
        self.ignored += int((~labelled).sum())
        self.moving_ignored += int((moving & ~labelled).sum())
        band = np.digitize(speed, SPEED_BANDS_MPS)
        bins = len(self.band_points)
        self.band_points += np.bincount(band[moving & labelled], minlength=bins)
        self.band_dynamic += np.bincount(band[moving & (mask == DYNAMIC)], minlength=bins)
        if range_m is not None:
            ring = np.digitize(range_m, RANGE_BANDS_M)
            rings = len(self.range_dynamic)
            dynamic = mask == DYNAMIC
            self.range_dynamic += np.bincount(ring[dynamic], minlength=rings)
            self.range_dynamic_correct += np.bincount(ring[dynamic & moving], minlength=rings)
            self.range_moving += np.bincount(ring[moving & labelled], minlength=rings)
            self.range_moving_found += np.bincount(ring[moving & dynamic], minlength=rings)
        self.static_labelled += int((mask == STATIC).sum())
        self.static_correct += int(((mask == STATIC) & ~moving).sum())
        self.dynamic_labelled += int((mask == DYNAMIC).sum())
        self.dynamic_correct += int(((mask == DYNAMIC) & moving).sum())
        moving_ids = set(instance[moving].tolist())
        self.moving_objects += len(moving_ids)
        with_piece = set()
        for piece in np.unique(pieces[pieces != NO_PIECE]):
            owners, counts = np.unique(instance[pieces == piece], return_counts=True)
            major = owners[np.argmax(counts)]
            self.piece_purity.append(float(counts.max() / counts.sum()))
            if major in moving_ids:
                self.moving_pieces += 1
                with_piece.add(major)
        self.moving_objects_with_piece += len(with_piece)

    def summary(self) -> dict[str, float]:
        """Rates (NaN where a denominator is 0)."""
        def rate(num: float, den: float) -> float:
            return float(num / den) if den else float("nan")

        return {
            "sweeps": self.sweeps,
            "moving_recall": rate(self.band_dynamic.sum(), self.band_points.sum()),
            # over SPEED_BANDS_MPS[0]: what tau3D is designed to catch
            "moving_recall_fast": rate(self.band_dynamic[1:].sum(), self.band_points[1:].sum()),
            "moving_recall_by_speed": {name: rate(d, n) for name, d, n in
                                       zip(speed_band_names(), self.band_dynamic, self.band_points)},
            "dynamic_precision_by_range": {name: rate(c, d) for name, c, d in
                                           zip(range_band_names(), self.range_dynamic_correct, self.range_dynamic)},
            "moving_recall_by_range": {name: rate(f, n) for name, f, n in
                                       zip(range_band_names(), self.range_moving_found, self.range_moving)},
            "static_precision": rate(self.static_correct, self.static_labelled),
            "dynamic_precision": rate(self.dynamic_correct, self.dynamic_labelled),
            "ignored_fraction": rate(self.ignored, self.points),
            "moving_ignored_fraction": rate(self.moving_ignored, self.band_points.sum() + self.moving_ignored),
            "piece_purity": float(np.mean(self.piece_purity)) if self.piece_purity else float("nan"),
            "pieces": len(self.piece_purity),
            "pieces_per_moving_object": rate(self.moving_pieces, self.moving_objects_with_piece),
            "moving_objects_with_piece": rate(self.moving_objects_with_piece, self.moving_objects),
        }
