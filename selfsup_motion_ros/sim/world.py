"""The world of one scene: ground, road lattice, static boxes, moving actors and the ego, queried at any time.

Every object is an upright oriented box (yaw only) standing on the ground; objects keep one index into the object
table for the whole scene (its persistent instance id). Index 0 is the ego itself, seen by the LiDAR (its roof) but
never drawn by the cameras and never part of the ground truth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from selfsup_motion_ros.core.geometry import se3
from selfsup_motion_ros.core.types import BoxSet, TrackedBox
from selfsup_motion_ros.sim.config import SimConfig, rpy_to_rotation
from selfsup_motion_ros.sim.motion import interpolate_stacked
from selfsup_motion_ros.sim.roads import RoadLattice
from selfsup_motion_ros.sim.terrain import Terrain

EGO_INDEX = 0
GROUND_ID = -1  # instance buffer / per-point id of the ground
NO_HIT_ID = -2  # sky (cameras) or no return (never in a LiDAR sweep)
GT_RADIUS = 80.0  # m around the ego within which ground-truth boxes are reported


@dataclass
class Boxes:
    """Upright oriented boxes at one instant, in map.

    Attributes:
        centre: (N, 3) box centre [m]; yaw: (N,) [rad]; size: (N, 3) length, width, height [m];
        velocity: (N, 3) [m/s]; index: (N,) int64 index into the world's object table.
    """

    centre: np.ndarray
    yaw: np.ndarray
    size: np.ndarray
    velocity: np.ndarray
    index: np.ndarray

    def __len__(self) -> int:
        return len(self.index)

    def select(self, keep: np.ndarray) -> Boxes:
        """The boxes where the (N,) bool or index array ``keep`` selects."""
        return Boxes(self.centre[keep], self.yaw[keep], self.size[keep], self.velocity[keep], self.index[keep])


@dataclass
class World:
    """A generated scene (see ``selfsup_motion_ros.sim.layout.generate_world``).

    Attributes:
        config, seed, duration_s: what it was generated from.
        terrain, roads: the ground and the lattice.
        times: (T,) uniform time grid [s] from 0 past duration_s on which the tracks are sampled.
        ego: (xy (T, 2), yaw (T,), speed (T,)) of base_link.
        static: boxes that never move (velocity 0).
        actors: (xy (T, Na, 2), yaw (T, Na), speed (T, Na)) of the moving actors' box centres.
        actor_size: (Na, 3); actor_index: (Na,) object indices of the actors.
        instance_id, category: (No,) per object (category "" = unannotated structure); material: (No,) int64
            kind index; colour: (No, 3) uint8 RGB base colour.
    """

    config: SimConfig
    seed: int
    duration_s: float
    terrain: Terrain
    roads: RoadLattice
    times: np.ndarray
    ego: tuple[np.ndarray, np.ndarray, np.ndarray]
    static: Boxes
    actors: tuple[np.ndarray, np.ndarray, np.ndarray]
    actor_size: np.ndarray
    actor_index: np.ndarray
    instance_id: tuple[str, ...]
    category: tuple[str, ...]
    material: np.ndarray
    colour: np.ndarray

    def _check_time(self, t: float) -> None:
        if not 0.0 <= t <= self.times[-1] + 1e-9:
            raise ValueError(f"time {t} s is outside the scene [0, {self.times[-1]:.3f}] s")

    def ego_state(self, t: float) -> tuple[np.ndarray, float, float]:
        """Ego (2,) xy [m], yaw [rad] and speed [m/s] at scene time t [s]."""
        self._check_time(t)
        xy, yaw, speed = interpolate_stacked(tuple(a[:, None, ...] for a in self.ego), self.times, t)
        return xy[0], float(yaw[0]), float(speed[0])

    def ego_pose(self, t: float) -> np.ndarray:
        """(4, 4) T_map_base at scene time t [s]: on the ground, pitched and rolled with its slope."""
        xy, yaw, _ = self.ego_state(t)
        z = float(self.terrain.height(xy[0], xy[1]))
        grad = self.terrain.gradient(xy[0], xy[1])
        forward = np.array([np.cos(yaw), np.sin(yaw)])
        left = np.array([-np.sin(yaw), np.cos(yaw)])
        pitch = -np.arctan(grad @ forward)
        roll = np.arctan(grad @ left)
        return se3(rpy_to_rotation(roll, pitch, yaw), np.array([xy[0], xy[1], z]))

    def boxes_at(self, t: float, *, include_ego: bool) -> Boxes:
        """Every box at scene time t [s]: static ones, actors and (optionally) the ego's body."""
        self._check_time(t)
        parts = [self.static, self._actor_boxes(t)]
        if include_ego:
            parts.insert(0, self._ego_box(t))
        return Boxes(*(np.concatenate([getattr(p, f) for p in parts]) for f in
                       ("centre", "yaw", "size", "velocity", "index")))

    def _actor_boxes(self, t: float) -> Boxes:
        xy, yaw, speed = interpolate_stacked(self.actors, self.times, t)
        return self._standing_boxes(xy, yaw, speed, self.actor_size, self.actor_index)

    def _standing_boxes(self, xy: np.ndarray, yaw: np.ndarray, speed: np.ndarray, size: np.ndarray,
                        index: np.ndarray) -> Boxes:
        z = self.terrain.height(xy[:, 0], xy[:, 1])
        heading = np.stack([np.cos(yaw), np.sin(yaw)], axis=1)
        vz = np.einsum("ij,ij->i", self.terrain.gradient(xy[:, 0], xy[:, 1]), heading) * speed
        centre = np.column_stack([xy, z + size[:, 2] / 2]) if len(xy) else np.zeros((0, 3))
        velocity = np.column_stack([heading * speed[:, None], vz]) if len(xy) else np.zeros((0, 3))
        return Boxes(centre, yaw, size, velocity, index)

    def _ego_box(self, t: float) -> Boxes:
        ego = self.config.ego
        xy, yaw, speed = self.ego_state(t)
        centre_xy = xy + ego.box_offset_x * np.array([np.cos(yaw), np.sin(yaw)])
        return self._standing_boxes(centre_xy[None], np.array([yaw]), np.array([speed]),
                                    np.array([ego.size], dtype=np.float64), np.array([EGO_INDEX]))

    def box_set(self, t: float, *, stamp_ns: int) -> BoxSet:
        """Ground truth at scene time t [s]: annotated boxes within GT_RADIUS of the ego, frame ``map``."""
        boxes = self.boxes_at(t, include_ego=False)
        ego_xy, _, _ = self.ego_state(t)
        near = np.linalg.norm(boxes.centre[:, :2] - ego_xy, axis=1) < GT_RADIUS
        rows = np.array([i for i in np.flatnonzero(near) if self.category[int(boxes.index[i])]], dtype=np.int64)
        # All poses at once: building them box by box took most of the time of a sweep's ground truth.
        c, s = np.cos(boxes.yaw[rows]), np.sin(boxes.yaw[rows])
        poses = np.zeros((len(rows), 4, 4))
        poses[:, 0, 0], poses[:, 0, 1], poses[:, 1, 0], poses[:, 1, 1] = c, -s, s, c
        poses[:, 2, 2] = poses[:, 3, 3] = 1.0
        poses[:, :3, 3] = boxes.centre[rows]
        size, velocity = boxes.size[rows], boxes.velocity[rows]
        out = []
        for k, i in enumerate(rows):
            idx = int(boxes.index[i])
            out.append(TrackedBox(instance_id=self.instance_id[idx], category=self.category[idx],
                                  T_frame_box=poses[k], size=size[k], velocity=velocity[k]))
        return BoxSet(stamp_ns=stamp_ns, frame_id="map", boxes=out)
