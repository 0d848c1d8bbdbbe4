"""A picture of one instant of a scene: the sweep in bird's-eye view (coloured by height, ground-truth boxes drawn)
beside the six camera images, as one RGB image / PNG. Drawn with OpenCV only."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from selfsup_motion_ros.core.geometry import invert_se3, transform_points
from selfsup_motion_ros.core.types import BoxSet
from selfsup_motion_ros.sim.config import SimConfig
from selfsup_motion_ros.sim.layout import generate_world
from selfsup_motion_ros.sim.rig import Rig
from selfsup_motion_ros.sim.scene import cast_sweep

_TILE_W = 640
_BEV_RANGE = 36.0  # m around the ego shown in the BEV panel
_HEIGHT_RANGE = (-0.3, 3.2)  # m above base_link (the ground) mapped onto the colour map
# nuScenes' usual layout: front row left-to-right, back row left-to-right.
_GRID = (("cam_front_left", "cam_front", "cam_front_right"), ("cam_back_left", "cam_back", "cam_back_right"))
_CATEGORY_BGR = {"vehicle.car": (255, 160, 60), "vehicle.truck": (40, 150, 255), "vehicle.bus": (40, 110, 255),
                 "vehicle.bicycle": (255, 80, 255), "human.pedestrian": (60, 60, 255)}
_OTHER_BGR = (80, 230, 230)


def _category_colour(category: str) -> tuple[int, int, int]:
    return next((c for prefix, c in _CATEGORY_BGR.items() if category.startswith(prefix)), _OTHER_BGR)


def bev_panel(points_base: np.ndarray, boxes: BoxSet, T_base_map: np.ndarray, *, size: int,
              ego_size: tuple[float, float, float], ego_offset_x: float) -> np.ndarray:
    """BGR (size, size, 3) bird's-eye view, +x (forward) up, +y left, centred on base_link.

    Args:
        points_base: (N, 3+) points in base_link [m]; coloured by height.
        boxes: ground truth in map; T_base_map: (4, 4) map -> base_link at the sweep.
        ego_size, ego_offset_x: the ego box (length, width, height) and its centre ahead of base_link [m].
    """
    scale = size / (2 * _BEV_RANGE)
    panel = np.full((size, size, 3), 18, dtype=np.uint8)

    def to_px(xy: np.ndarray) -> np.ndarray:
        return np.stack([size / 2 - xy[:, 1] * scale, size / 2 - xy[:, 0] * scale], axis=1)

    for r in range(10, int(_BEV_RANGE * 1.5), 10):
        cv2.circle(panel, (size // 2, size // 2), int(r * scale), (55, 55, 55), 1, cv2.LINE_AA)
    px = to_px(points_base[:, :2]).astype(np.int64)
    inside = (px[:, 0] >= 0) & (px[:, 0] < size) & (px[:, 1] >= 0) & (px[:, 1] < size)
    lo, hi = _HEIGHT_RANGE
    level = np.clip((points_base[inside, 2] - lo) / (hi - lo) * 255, 0, 255).astype(np.uint8)
    colours = cv2.applyColorMap(level.reshape(-1, 1), cv2.COLORMAP_TURBO).reshape(-1, 3)
    order = np.argsort(points_base[inside, 2])  # higher points on top
    dots = px[inside][order]
    for du, dv in ((0, 0), (1, 0), (0, 1), (1, 1)):  # 2 x 2 px dots
        u, v = np.minimum(dots[:, 0] + du, size - 1), np.minimum(dots[:, 1] + dv, size - 1)
        panel[v, u] = colours[order]
    for box in boxes.boxes:
        T = T_base_map @ box.T_frame_box
        half = box.size[:2] / 2
        local = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]]) * half
        corners = local @ T[:2, :2].T + T[:2, 3]
        colour = _category_colour(box.category)
        cv2.polylines(panel, [np.round(to_px(corners)).astype(np.int32)], True, colour, 1, cv2.LINE_AA)
        speed = float(np.linalg.norm(box.velocity[:2]))
        if speed > 0.2:
            v_base = T_base_map[:2, :2] @ box.velocity[:2]
            tip = to_px(np.array([T[:2, 3], T[:2, 3] + v_base]))  # 1 s of motion
            cv2.arrowedLine(panel, tuple(np.round(tip[0]).astype(int)), tuple(np.round(tip[1]).astype(int)),
                            colour, 1, cv2.LINE_AA, tipLength=0.2)
    ego = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]]) * np.array(ego_size[:2]) / 2 + [ego_offset_x, 0.0]
    cv2.polylines(panel, [np.round(to_px(ego)).astype(np.int32)], True, (255, 255, 255), 2, cv2.LINE_AA)
    cv2.putText(panel, f"LiDAR BEV +-{_BEV_RANGE:.0f} m, colour = height, arrows = 1 s of GT motion", (10, 24),
                cv2.FONT_HERSHEY_SIMPLEX, 0.5, (230, 230, 230), 1, cv2.LINE_AA)
    return panel


def compose(bev_bgr: np.ndarray, images: dict[str, np.ndarray], *, title: str) -> np.ndarray:
    """RGB image: the BEV panel left, the six camera images (RGB) in nuScenes' 2 x 3 grid right."""
    tiles = []
    for row in _GRID:
        cells = []
        for name in row:
            img = images[name]
            tile_h = round(_TILE_W * img.shape[0] / img.shape[1])
            tile = cv2.cvtColor(cv2.resize(img, (_TILE_W, tile_h), interpolation=cv2.INTER_AREA), cv2.COLOR_RGB2BGR)
            cv2.putText(tile, name, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 3, cv2.LINE_AA)
            cv2.putText(tile, name, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 1, cv2.LINE_AA)
            cells.append(tile)
        tiles.append(np.hstack(cells))
    grid = np.vstack(tiles)
    bev = cv2.resize(bev_bgr, (grid.shape[0], grid.shape[0]), interpolation=cv2.INTER_AREA)
    canvas = np.hstack([bev, grid])
    cv2.putText(canvas, title, (10, canvas.shape[0] - 12), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (230, 230, 230), 1,
                cv2.LINE_AA)
    return cv2.cvtColor(canvas, cv2.COLOR_BGR2RGB)


def scene_snapshot(config: SimConfig, *, seed: int, duration_s: float, t: float | None = None) -> np.ndarray:
    """RGB snapshot of scene ``seed`` at the sweep nearest scene time t [s] (default: mid-scene); the cameras are
    rendered at that same instant."""
    world = generate_world(config, seed=seed, duration_s=duration_s)
    rig = Rig(config)
    n_sweeps = max(1, int(np.ceil(duration_s * config.lidar.rate_hz - 1e-9)))
    index = int(np.clip(round((duration_s / 2 if t is None else t) * config.lidar.rate_hz), 0, n_sweeps - 1))
    t_sweep = index / config.lidar.rate_hz
    returns = cast_sweep(world, rig, index)
    points_base = transform_points(rig.T_base_lidar, returns.points)
    T_base_map = invert_se3(world.ego_pose(t_sweep))
    boxes = world.box_set(t_sweep, stamp_ns=0)
    bev = bev_panel(points_base, boxes, T_base_map, size=1080, ego_size=config.ego.size,
                    ego_offset_x=config.ego.box_offset_x)
    images = {name: cam.render(world, t_sweep).image for name, cam in rig.cameras.items()}
    _, _, speed = world.ego_state(t_sweep)
    title = (f"seed {seed}  t = {t_sweep:.2f} s  ego {speed:.1f} m/s  {len(returns.points)} points  "
             f"{len(boxes.boxes)} GT boxes")
    return compose(bev, images, title=title)


def write_png(path: str | Path, image_rgb: np.ndarray) -> Path:
    """Write an (H, W, 3) uint8 RGB image as PNG; returns the path."""
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise ValueError(f"snapshot path must end in .png, got {str(path)!r}")
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), cv2.cvtColor(image_rgb, cv2.COLOR_RGB2BGR)):
        raise ValueError(f"could not write PNG {path}")
    return path
