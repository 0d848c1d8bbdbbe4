"""Pictures of the labels, as in the paper's figures 3 and 4: per camera the image, its colour-coded flow, the mask
and the pieces projected onto it; and a BEV view of the mask and the pieces. PNG files via OpenCV."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from skimage.segmentation import find_boundaries

from selfsup_motion_ros.core.bev import GridConfig
from selfsup_motion_ros.core.bev_motion import flow_to_rgb
from selfsup_motion_ros.labels.mask import DYNAMIC, IGNORE, STATIC
from selfsup_motion_ros.labels.pieces import NO_PIECE
from selfsup_motion_ros.labels.pipeline import CameraDebug, SweepLabels

MASK_COLOURS = {STATIC: (0, 0, 0), DYNAMIC: (0, 200, 0), IGNORE: (150, 180, 230)}
GROUND_COLOUR = (150, 150, 150)
NO_PIECE_COLOUR = (205, 205, 205)
_BACKDROP = (GROUND_COLOUR, MASK_COLOURS[IGNORE], NO_PIECE_COLOUR)


def piece_colours(pieces: np.ndarray) -> np.ndarray:
    """(N, 3) uint8 RGB colour per point: one stable random colour per piece id, grey for none."""
    rng = np.random.default_rng(7)
    palette = rng.integers(40, 230, size=(int(pieces.max(initial=-1)) + 1, 3)).astype(np.uint8)
    out = np.empty((len(pieces), 3), dtype=np.uint8)
    out[:] = NO_PIECE_COLOUR
    has = pieces != NO_PIECE
    out[has] = palette[pieces[has]]
    return out


def mask_colours(mask: np.ndarray, ground: np.ndarray) -> np.ndarray:
    """(N, 3) uint8 RGB colour per point: static black (ground grey), dynamic green, ignored light blue."""
    out = np.empty((len(mask), 3), dtype=np.uint8)
    for state, colour in MASK_COLOURS.items():
        out[mask == state] = colour
    out[ground & (mask == STATIC)] = GROUND_COLOUR
    return out


def _dots(image: np.ndarray, uv: np.ndarray, colours: np.ndarray, radius: int) -> np.ndarray:
    out = image.copy()
    for (u, v), c in zip(np.round(uv).astype(int), colours):
        cv2.circle(out, (int(u), int(v)), radius, tuple(int(x) for x in c), -1)
    return out


def camera_picture(debug: CameraDebug, labels: SweepLabels, *, radius: int = 2) -> np.ndarray:
    """(2H, 2W, 3) uint8 RGB: image | colour-coded flow (SLIC boundaries) / mask on the image | pieces on it."""
    image = debug.pair.image0 if debug.pair.image0.ndim == 3 else np.repeat(debug.pair.image0[..., None], 3, 2)
    height, width = image.shape[:2]
    flow_rgb = flow_to_rgb(debug.flow)
    segments = cv2.resize(debug.segments.segments, (width, height), interpolation=cv2.INTER_NEAREST)
    bounds = find_boundaries(segments, mode="inner")
    flow_rgb[bounds] = (60, 60, 60)
    vis = debug.evidence.visible
    uv = debug.evidence.projection.uv0[vis]
    faded = (image * 0.6 + 100).astype(np.uint8)
    mask_img = _dots(faded, uv, mask_colours(labels.mask, labels.ground)[vis], radius)
    piece_img = _dots(faded, uv, piece_colours(labels.pieces)[vis], radius)
    return np.concatenate([np.concatenate([image, flow_rgb], 1), np.concatenate([mask_img, piece_img], 1)], 0)


def bev_picture(points: np.ndarray, labels: SweepLabels, *, grid: GridConfig, pixel: float = 0.125) -> np.ndarray:
    """(H, 2W, 3) uint8 RGB BEV of the grid crop, +x right and +y up: mask (left) and pieces (right)."""
    width = int(round((grid.x_range[1] - grid.x_range[0]) / pixel))
    height = int(round((grid.y_range[1] - grid.y_range[0]) / pixel))
    inside = grid.in_crop(points)
    col = ((points[inside, 0] - grid.x_range[0]) / pixel).astype(int)
    row = height - 1 - ((points[inside, 1] - grid.y_range[0]) / pixel).astype(int)
    tiles = []
    for colours in (mask_colours(labels.mask, labels.ground), piece_colours(labels.pieces)):
        tile = np.full((height, width, 3), 255, dtype=np.uint8)
        chosen = colours[inside]
        # draw the grey (ignored / no piece) points first so that labelled points stay on top
        backdrop = np.zeros(len(chosen), dtype=bool)
        for colour in _BACKDROP:
            backdrop |= np.all(chosen == colour, axis=1)
        order = np.argsort(~backdrop, kind="stable")
        for dr in (0, 1):
            for dc in (0, 1):
                tile[np.clip(row[order] + dr, 0, height - 1), np.clip(col[order] + dc, 0, width - 1)] = chosen[order]
        cv2.circle(tile, (width // 2, height // 2), 4, (220, 0, 0), -1)  # the ego
        tiles.append(tile)
    return np.concatenate([tiles[0], np.full((height, 4, 3), 80, np.uint8), tiles[1]], 1)


def save_pictures(directory: str | Path, stem: str, points: np.ndarray, labels: SweepLabels, *,
                  grid: GridConfig) -> list[Path]:
    """Write ``<stem>_bev.png`` and ``<stem>_<camera>.png`` (needs ``labels.debug``); returns the paths."""
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    pictures = [(f"{stem}_bev.png", bev_picture(points, labels, grid=grid))]
    pictures += [(f"{stem}_{d.pair.calibration.camera}.png", camera_picture(d, labels)) for d in labels.debug]
    for name, rgb in pictures:
        path = out / name
        if not cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)):
            raise OSError(f"could not write picture {path}")
        written.append(path)
    return written
