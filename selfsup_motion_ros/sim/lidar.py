"""The spinning LiDAR: a grid of beams x azimuth steps ray-cast against the boxes and the ground.

Rays are cast only against the boxes whose angular footprint (azimuth interval, elevation interval seen from the
sensor) contains them: each box yields the ray-box pairs of its footprint, which are slab-tested in one vectorised
pass, and each ray keeps its nearest hit. The rolling azimuth is not modelled: a whole sweep is cast from the sensor
pose at the sweep stamp, with the world frozen at that instant.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from selfsup_motion_ros.sim.boxes import box_corners, ray_box_hits
from selfsup_motion_ros.sim.config import LidarConfig
from selfsup_motion_ros.sim.materials import GROUND_REFLECTIVITY, REFLECTIVITY
from selfsup_motion_ros.sim.world import GROUND_ID, Boxes, World

_ELEVATION_MARGIN = math.radians(0.3)  # slack of the per-box beam interval beyond the sensor's tilt


@dataclass
class LidarReturns:
    """One simulated sweep in the LiDAR frame.

    Attributes:
        points: (N, 4) float32 x, y, z [m], intensity (0..255).
        ring: (N,) uint16 beam index (0 = lowest beam).
        instance: (N,) int64 object index of what each ray hit (``World.instance_id``), GROUND_ID for the ground.
    """

    points: np.ndarray
    ring: np.ndarray
    instance: np.ndarray


class Lidar:
    """Ray caster for one LiDAR configuration; rays are ordered azimuth-major (firing order), beam-minor."""

    def __init__(self, config: LidarConfig, T_base_lidar: np.ndarray) -> None:
        self.config = config
        self.T_base_lidar = np.asarray(T_base_lidar, dtype=np.float64)
        self.elevations = config.elevations()
        self.azimuth_step = 2 * math.pi / config.azimuth_steps
        az = np.arange(config.azimuth_steps) * self.azimuth_step
        el = self.elevations
        # (A, B, 3) unit directions in the LiDAR frame, flattened to ray = col * beams + beam.
        dirs = np.stack([np.cos(el)[None] * np.cos(az)[:, None], np.cos(el)[None] * np.sin(az)[:, None],
                         np.broadcast_to(np.sin(el)[None], (len(az), len(el)))], axis=-1)
        self.dirs = dirs.reshape(-1, 3)

    @property
    def ray_count(self) -> int:
        return len(self.dirs)

    def cast(self, world: World, t: float, rng: np.random.Generator) -> LidarReturns:
        """Sweep at scene time t [s]; ``rng`` draws the range noise, dropouts and intensity noise."""
        T_map_lidar = world.ego_pose(t) @ self.T_base_lidar
        origin, rot = T_map_lidar[:3, 3], T_map_lidar[:3, :3]
        dirs_map = self.dirs @ rot.T
        boxes = world.boxes_at(t, include_ego=True)
        dist, obj, cos_inc = self._cast_boxes(boxes, origin, rot, dirs_map)
        t_ground = world.terrain.intersect(origin, dirs_map, max_t=self.config.max_range)
        ground = t_ground < dist
        dist = np.where(ground, t_ground, dist)
        obj = np.where(ground, GROUND_ID, obj)
        cos_inc = np.where(ground, np.abs(dirs_map[:, 2]), cos_inc)
        cfg = self.config
        keep = (dist >= cfg.min_range) & (dist <= cfg.max_range) & (rng.random(len(dist)) >= cfg.dropout)
        ray = np.flatnonzero(keep)
        rng_noise = rng.normal(0.0, cfg.range_noise, size=len(ray))
        hit_obj = obj[ray]
        on_ground = hit_obj == GROUND_ID
        reflect = np.empty(len(ray), dtype=np.float32)
        reflect[~on_ground] = REFLECTIVITY[world.material[hit_obj[~on_ground]]]
        hit = origin + dist[ray[on_ground], None] * dirs_map[ray[on_ground]]
        reflect[on_ground] = GROUND_REFLECTIVITY[world.roads.surface(hit[:, 0], hit[:, 1])]
        intensity = reflect * (0.35 + 0.65 * cos_inc[ray]) * rng.lognormal(0.0, 0.15, size=len(ray))
        r = dist[ray] + rng_noise
        points = np.empty((len(ray), 4), dtype=np.float32)
        points[:, :3] = self.dirs[ray] * r[:, None]
        points[:, 3] = np.clip(intensity, 0.0, 255.0)
        ring = (ray % cfg.beams).astype(np.uint16)
        return LidarReturns(points=points, ring=ring, instance=hit_obj)

    def _cast_boxes(self, boxes: Boxes, origin: np.ndarray, rot: np.ndarray,
                    dirs_map: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per ray: nearest box distance [m] (inf if none), object index (-2 if none), |cos| of incidence."""
        n_rays = self.ray_count
        dist = np.full(n_rays, np.inf)
        obj = np.full(n_rays, -2, dtype=np.int64)
        cos_inc = np.zeros(n_rays)
        reach = self.config.max_range + np.linalg.norm(boxes.size, axis=1) / 2
        boxes = boxes.select(np.linalg.norm(boxes.centre[:, :2] - origin[:2], axis=1) < reach)
        if len(boxes) == 0:
            return dist, obj, cos_inc
        box_id, ray = self._footprint_pairs(boxes, origin, rot)
        if len(ray) == 0:
            return dist, obj, cos_inc
        # Planar (one row per axis) ray-box pairs: every operation runs along the pairs.
        c, s = np.cos(boxes.yaw).take(box_id), np.sin(boxes.yaw).take(box_id)
        rel = (origin - boxes.centre).T
        rx, ry = rel[0].take(box_id), rel[1].take(box_id)
        o_box = np.stack([c * rx + s * ry, -s * rx + c * ry, rel[2].take(box_id)])
        dx, dy, dz = (dirs_map[:, k].take(ray) for k in range(3))
        d_box = np.stack([c * dx + s * dy, -s * dx + c * dy, dz])
        t_hit, axis = ray_box_hits(o_box, d_box, (boxes.size / 2).T.take(box_id, axis=1))
        hit = np.isfinite(t_hit)
        ray, box_id, t_hit, axis, d_box = ray[hit], box_id[hit], t_hit[hit], axis[hit], d_box[:, hit]
        np.minimum.at(dist, ray, t_hit)
        win = t_hit == dist[ray]
        obj[ray[win]] = boxes.index[box_id[win]]
        cos_inc[ray[win]] = np.abs(np.take_along_axis(d_box[:, win], axis[win][None], axis=0)[0])
        return dist, obj, cos_inc

    def _footprint_pairs(self, boxes: Boxes, origin: np.ndarray, rot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(box, ray) index pairs of the rays inside each box's azimuth and elevation interval."""
        cfg = self.config
        corners = box_corners(boxes)  # (N, 8, 3) map
        local = (corners - origin) @ rot  # LiDAR frame
        az = np.arctan2(local[..., 1], local[..., 0])
        az_c = np.arctan2(local[..., 1].mean(axis=1), local[..., 0].mean(axis=1))
        rel = np.mod(az - az_c[:, None] + np.pi, 2 * np.pi) - np.pi
        az_lo, az_hi = az_c + rel.min(axis=1), az_c + rel.max(axis=1)
        # Horizontal distance from the sensor to the footprint rectangle (0 if the sensor is above/below it).
        c, s = np.cos(boxes.yaw), np.sin(boxes.yaw)
        rx, ry = origin[0] - boxes.centre[:, 0], origin[1] - boxes.centre[:, 1]
        bx, by = c * rx + s * ry, -s * rx + c * ry
        half = boxes.size / 2
        d_min = np.hypot(np.clip(np.abs(bx) - half[:, 0], 0, None), np.clip(np.abs(by) - half[:, 1], 0, None))
        d_max = np.hypot(np.abs(bx) + half[:, 0], np.abs(by) + half[:, 1])
        above = d_min == 0.0
        z_top = boxes.centre[:, 2] + half[:, 2] - origin[2]
        z_bot = boxes.centre[:, 2] - half[:, 2] - origin[2]
        el_top = np.arctan2(z_top, np.where(z_top > 0, d_min, d_max))
        el_bot = np.arctan2(z_bot, np.where(z_bot < 0, d_min, d_max))
        tilt = math.acos(float(np.clip(rot[2, 2], -1.0, 1.0))) + _ELEVATION_MARGIN
        b0 = np.searchsorted(self.elevations, el_bot - tilt)
        b1 = np.searchsorted(self.elevations, el_top + tilt, side="right")
        c0 = np.ceil(az_lo / self.azimuth_step).astype(np.int64) - 1
        c1 = np.floor(az_hi / self.azimuth_step).astype(np.int64) + 1
        c0 = np.where(above, 0, c0)
        c1 = np.where(above, cfg.azimuth_steps - 1, c1)
        nb = np.clip(b1 - b0, 0, None)
        nc = np.clip(c1 - c0 + 1, 0, cfg.azimuth_steps)
        counts = nb * nc
        box_id = np.repeat(np.arange(len(boxes)), counts)
        local_k = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
        ncb = nc[box_id]
        beam = b0[box_id] + local_k // ncb
        col = np.mod(c0[box_id] + local_k % ncb, cfg.azimuth_steps)
        return box_id, col * cfg.beams + beam
