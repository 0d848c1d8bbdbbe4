"""Rigid pieces (paper "Piecewise Rigidity Loss"): SLIC over-segmentation of each camera's flow image, carried to the
points by projection, cleaned of occluded points, fused across cameras and BEV cells, and pruned."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from skimage.segmentation import slic

from selfsup_motion_ros.core.bev import GridConfig
from selfsup_motion_ros.core.bev_motion import flow_to_rgb
from selfsup_motion_ros.labels.config import PiecesConfig
from selfsup_motion_ros.labels.ego_flow import FlowField
from selfsup_motion_ros.labels.mask import STATIC

NO_PIECE = -1


def segment_flow(flow: FlowField, *, config: PiecesConfig) -> np.ndarray:
    """SLIC segments of the colour-coded flow at the pieces' working scale of its full-resolution image: (h, w)
    int32 labels from 0."""
    width, height = flow.image_size
    size = config.working_size(width, height)
    small = flow.values
    if size != (small.shape[1], small.shape[0]):
        shrink = size[0] < small.shape[1]
        small = cv2.resize(small, size, interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
    return slic(flow_to_rgb(small), n_segments=config.n_segments, compactness=config.compactness,
                max_num_iter=config.max_iter, start_label=0).astype(np.int32)


@dataclass
class CameraSegments:
    """One camera's segments and which points they cover.

    Attributes:
        segments: (h, w) int32 SLIC labels at the working scale.
        uv: (N, 2) pixel of each point in the full-resolution image (NaN where not visible).
        visible: (N,) bool.
        image_size: (width, height) of the full-resolution image [px].
    """

    segments: np.ndarray
    uv: np.ndarray
    visible: np.ndarray
    image_size: tuple[int, int]

    def point_segments(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(point index, segment label, distance to the image centre normalised to the half-diagonal) of the
        visible points."""
        idx = np.flatnonzero(self.visible)
        width, height = self.image_size
        h, w = self.segments.shape
        col = np.clip((self.uv[idx, 0] * w / width).astype(np.int64), 0, w - 1)
        row = np.clip((self.uv[idx, 1] * h / height).astype(np.int64), 0, h - 1)
        centre = np.array([(width - 1) / 2, (height - 1) / 2])
        off_centre = np.linalg.norm(self.uv[idx] - centre, axis=1) / max(float(np.linalg.norm(centre)), 1.0)
        return idx, self.segments[row, col], off_centre


def _memberships(cameras: list[CameraSegments]) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Stack (point, global piece id, off-centre) over cameras; pieces are numbered camera after camera."""
    points, pieces, off = [], [], []
    offset = 0
    for cam in cameras:
        idx, seg, off_centre = cam.point_segments()
        points.append(idx)
        pieces.append(seg.astype(np.int64) + offset)
        off.append(off_centre)
        offset += int(cam.segments.max()) + 1 if cam.segments.size else 0
    if not points:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0), 0
    return np.concatenate(points), np.concatenate(pieces), np.concatenate(off), offset


def _occlusion_keep(piece: np.ndarray, dist: np.ndarray, n_pieces: int, margin: float) -> np.ndarray:
    """(M,) bool: memberships within ``margin`` [m] of their piece's nearest point (farther ones are occluded)."""
    d_min = np.full(n_pieces, np.inf)
    np.minimum.at(d_min, piece, dist)
    return dist <= d_min[piece] + margin


def _overlap_edges(point: np.ndarray, piece: np.ndarray, n_pieces: int, fraction: float) -> tuple[np.ndarray, ...]:
    """Piece pairs (a, b) of different cameras sharing more than ``fraction`` of the smaller piece's points."""
    size = np.bincount(piece, minlength=n_pieces)
    order = np.lexsort((piece, point))
    p_sorted, k_sorted = point[order], piece[order]
    same = p_sorted[1:] == p_sorted[:-1]
    # Consecutive memberships of one point give its piece pairs (3+ cameras per point are rare; chains still link).
    a, b = k_sorted[:-1][same], k_sorted[1:][same]
    if len(a) == 0:
        return a, b
    pairs, shared = np.unique(np.stack([a, b], axis=1), axis=0, return_counts=True)
    keep = shared > fraction * np.minimum(size[pairs[:, 0]], size[pairs[:, 1]])
    return pairs[keep, 0], pairs[keep, 1]


def fuse_pieces(points: np.ndarray, mask: np.ndarray, low: np.ndarray, cameras: list[CameraSegments], *,
                lidar_origin: np.ndarray, config: PiecesConfig, grid: GridConfig) -> np.ndarray:
    """(N,) int32 rigid piece id of every point (NO_PIECE for none); ids are 0..K-1.

    Args:
        points: (N, 3+) points [m] in the sweep's ego frame.
        mask: (N,) int8 static/dynamic mask.
        low: (N,) bool points of the ground band (never in a piece).
        cameras: segments of every camera that has a flow pair.
        lidar_origin: (2+,) LiDAR position in the points' frame [m]; the occlusion test uses BEV range from it.
    """
    n = len(points)
    point, piece, off_centre, n_pieces = _memberships(cameras)
    out = np.full(n, NO_PIECE, dtype=np.int32)
    if n_pieces == 0 or len(point) == 0:
        return out
    dist = np.linalg.norm(points[point, :2] - np.asarray(lidar_origin, dtype=np.float64)[:2], axis=1)
    keep = _occlusion_keep(piece, dist, n_pieces, config.occlusion_margin) & ~low[point]
    point, piece, off_centre = point[keep], piece[keep], off_centre[keep]
    if len(point) == 0:
        return out
    edge_a, edge_b = _overlap_edges(point, piece, n_pieces, config.camera_overlap)
    # A point seen by several cameras belongs to the piece of the camera that sees it nearest its image centre.
    order = np.lexsort((off_centre, point))
    first = np.r_[True, point[order][1:] != point[order][:-1]]
    primary_point, primary_piece = point[order][first], piece[order][first]
    cell = grid.linear_cell_of(points[primary_point])
    in_grid = cell >= 0
    # Graph over pieces and BEV cells: a piece joins every cell its points fall in; components are merged pieces.
    n_nodes = n_pieces + grid.width * grid.height
    rows = np.concatenate([edge_a, primary_piece[in_grid]])
    cols = np.concatenate([edge_b, n_pieces + cell[in_grid]])
    graph = coo_matrix((np.ones(len(rows), dtype=np.int8), (rows, cols)), shape=(n_nodes, n_nodes))
    _, component = connected_components(graph, directed=False)
    merged = component[primary_piece]
    out[primary_point] = _prune(merged, mask[primary_point], min_points=config.min_points,
                                max_static_fraction=config.max_static_fraction)
    return out


def _prune(label: np.ndarray, mask: np.ndarray, *, min_points: int, max_static_fraction: float) -> np.ndarray:
    """Relabel (M,) component ids to 0..K-1, dropping small and mostly static pieces (NO_PIECE)."""
    uniq, inverse, counts = np.unique(label, return_inverse=True, return_counts=True)
    static = np.bincount(inverse, weights=(mask == STATIC).astype(np.float64), minlength=len(uniq))
    keep = (counts > min_points) & (static <= max_static_fraction * counts)
    new_id = np.full(len(uniq), NO_PIECE, dtype=np.int32)
    new_id[keep] = np.arange(int(keep.sum()), dtype=np.int32)
    return new_id[inverse]
