"""The road lattice: roads along x = i * block and y = j * block, lanes with right-hand traffic, routes that go
straight or turn at intersections, and what the ground is made of at a map position (asphalt, paint, sidewalk,
lawn) for LiDAR intensity and camera texture.

Cross-section of a road, from its centre line outwards: ``lanes`` lanes, a bike lane, a parking strip (the curb is
its outer edge), the sidewalk, then the block with its buildings.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from selfsup_motion_ros.sim.config import WorldConfig
from selfsup_motion_ros.sim.motion import Path

# Ground surface kinds, shared by the LiDAR (reflectivity) and the cameras (texture).
ASPHALT, SIDEWALK, LAWN, WHITE_PAINT, YELLOW_PAINT = 0, 1, 2, 3, 4

_TURN_RADIUS = {1: 9.0, -1: 6.0}  # left (+1) and right (-1) turn radii [m]
_TURN_ROOM = 26.0  # m: an intersection closer than this cannot be turned at any more
_ARC_POINTS = 24
_DASH_PERIOD, _DASH_LENGTH = 9.0, 3.0  # m: lane divider dashes (period rounded to divide the block size)
_SURFACE_CELL = 0.03  # m: resolution of the precomputed ground-kind raster of one lattice period
_LINE_HALF_WIDTH = 0.075  # m
_CROSSWALK_STRIPE = 0.6  # m stripes and gaps of the zebra crossings


def wrap(x: np.ndarray, period: float) -> np.ndarray:
    """x modulo ``period`` in [0, period] of a float array, in its own precision (float32 stays float32);
    floor-based, several times cheaper than np.mod, which also fixes up signs."""
    x = np.asarray(x)
    p = x.dtype.type(period) if x.dtype.kind == "f" else float(period)
    return x - np.floor(x / p) * p


def _left(d: np.ndarray) -> np.ndarray:
    return np.array([-d[1], d[0]])


def _right(d: np.ndarray) -> np.ndarray:
    return np.array([d[1], -d[0]])


@dataclass(frozen=True)
class RoadLattice:
    """Geometry of the lattice, in metres (see the module docstring)."""

    block: float
    lane_width: float
    lanes: int
    bike_lane: float
    parking: float
    sidewalk: float

    @staticmethod
    def from_config(world: WorldConfig) -> RoadLattice:
        return RoadLattice(block=world.block_size, lane_width=world.lane_width, lanes=world.lanes,
                           bike_lane=world.bike_lane, parking=world.parking, sidewalk=world.sidewalk)

    @property
    def curb(self) -> float:
        """Centre line to curb [m]."""
        return self.lanes * self.lane_width + self.bike_lane + self.parking

    @property
    def sidewalk_outer(self) -> float:
        """Centre line to the building line [m]."""
        return self.curb + self.sidewalk

    def lane_offset(self, lane: int) -> float:
        """Centre of lane ``lane`` (0 = next to the centre line) right of the centre line [m]."""
        if not 0 <= lane < self.lanes:
            raise ValueError(f"lane must be in [0, {self.lanes}), got {lane}")
        return (lane + 0.5) * self.lane_width

    @property
    def bike_offset(self) -> float:
        return self.lanes * self.lane_width + 0.5 * self.bike_lane

    @property
    def parking_offset(self) -> float:
        return self.lanes * self.lane_width + self.bike_lane + 0.5 * self.parking

    def snap(self, point: np.ndarray) -> tuple[np.ndarray, float]:
        """The road nearest to ``point`` (2,): (unit direction along it (2,), signed lateral offset of the point to
        the direction's right [m]) for the +x or +y direction of that road."""
        x, y = float(point[0]), float(point[1])
        dx = x - round(x / self.block) * self.block
        dy = y - round(y / self.block) * self.block
        if abs(dx) < abs(dy):
            return np.array([0.0, 1.0]), dx
        return np.array([1.0, 0.0]), -dy

    def route(self, *, start: np.ndarray, direction: np.ndarray, offset: float, length: float,
              rng: np.random.Generator, turn_probability: float, turn_after: float = 0.0) -> Path:
        """A path along the lattice, ``offset`` metres right of the centre lines, turning at intersections.

        Args:
            start: (2,) start point in map [m], on a line ``offset`` right of a road's centre line.
            direction: (2,) unit axis direction of travel, one of (+-1, 0), (0, +-1).
            length: the path reaches at least this long [m] (then continues straight).
            turn_probability: chance of turning (left or right, evenly) at each intersection after ``turn_after`` m.
        """
        d = np.asarray(direction, dtype=np.float64)
        if not (np.isclose(np.abs(d).sum(), 1.0) and np.isclose(np.abs(d).max(), 1.0)):
            raise ValueError(f"route direction must be an axis unit vector, got {d.tolist()}")
        if length <= 0:
            raise ValueError(f"route length must be > 0 m, got {length}")
        pos = np.asarray(start, dtype=np.float64).copy()
        points = [pos.copy()]
        travelled = 0.0
        while travelled < length:
            axis = 0 if d[0] != 0 else 1
            sign = d[axis]
            k = math.floor(pos[axis] / self.block) + 1 if sign > 0 else math.ceil(pos[axis] / self.block) - 1
            while (k * self.block - pos[axis]) * sign < _TURN_ROOM:
                k += int(sign)
            ahead = (k * self.block - pos[axis]) * sign
            turn = 0
            if travelled + ahead > turn_after and rng.random() < turn_probability:
                turn = 1 if rng.random() < 0.5 else -1
            if turn == 0:
                pos = pos + ahead * d
                points.append(pos.copy())
                travelled += ahead
                continue
            arc, d_new, arc_length = self._turn(pos, d, axis, k, offset, turn)
            travelled += float(np.linalg.norm(arc[0] - pos)) + arc_length
            points.extend(arc)
            pos, d = arc[-1].copy(), d_new
        points.append(pos + 30.0 * d)
        return Path.from_polyline(np.array(points))

    def _turn(self, pos: np.ndarray, d: np.ndarray, axis: int, k: int, offset: float,
              turn: int) -> tuple[list[np.ndarray], np.ndarray, float]:
        d_new = _left(d) if turn > 0 else _right(d)
        corner = pos.copy()
        corner[axis] = k * self.block + offset * _right(d_new)[axis]
        radius = _TURN_RADIUS[turn]
        start = corner - radius * d
        centre = start + radius * (_left(d) if turn > 0 else _right(d))
        a0 = math.atan2(start[1] - centre[1], start[0] - centre[0])
        angles = a0 + turn * np.linspace(0.0, math.pi / 2, _ARC_POINTS)
        arc = [centre + radius * np.array([math.cos(a), math.sin(a)]) for a in angles]
        return arc, d_new, radius * math.pi / 2

    def surface(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Ground kind (ASPHALT, SIDEWALK, ...) at map x, y (same shape) [m], from a 3 cm raster of one period."""
        raster, per_metre = surface_raster(self)
        n = int(round(self.block * per_metre))
        i = (wrap(y, self.block) * per_metre).astype(np.int64)
        j = (wrap(x, self.block) * per_metre).astype(np.int64)
        np.minimum(i, n - 1, out=i)
        np.minimum(j, n - 1, out=j)
        i *= n
        i += j
        return raster.take(i)

    def surface_exact(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Ground kind (ASPHALT, SIDEWALK, LAWN, WHITE_PAINT, YELLOW_PAINT) at map positions x, y (same shape) [m]."""
        ox = x - np.round(x / self.block) * self.block
        oy = y - np.round(y / self.block) * self.block
        ax, ay = np.abs(ox), np.abs(oy)
        on_v, on_h = ax < self.curb, ay < self.curb
        kind = np.full(np.shape(x), LAWN, dtype=np.uint8)
        kind[(ax < self.sidewalk_outer) | (ay < self.sidewalk_outer)] = SIDEWALK
        kind[on_v | on_h] = ASPHALT
        # Markings of the horizontal roads (outside intersections), then of the vertical ones with axes swapped.
        for lateral, along, cross_dist, on_this, on_other in ((ay, x, ax, on_h, on_v), (ax, y, ay, on_v, on_h)):
            open_road = on_this & ~on_other
            self._paint_lines(kind, lateral, along, open_road)
            zebra = on_this & (cross_dist > self.curb + 0.5) & (cross_dist < self.curb + 3.5) \
                & (lateral < self.lanes * self.lane_width) & (np.mod(lateral, 2 * _CROSSWALK_STRIPE) < _CROSSWALK_STRIPE)
            kind[zebra] = WHITE_PAINT
        return kind

    def _paint_lines(self, kind: np.ndarray, lateral: np.ndarray, along: np.ndarray, where: np.ndarray) -> None:
        kind[where & (np.abs(lateral - 0.15) < _LINE_HALF_WIDTH)] = YELLOW_PAINT
        kind[where & (np.abs(lateral - self.lanes * self.lane_width) < _LINE_HALF_WIDTH)] = WHITE_PAINT
        period = self.block / max(1, round(self.block / _DASH_PERIOD))
        dash = np.mod(along, period) < _DASH_LENGTH
        for lane in range(1, self.lanes):
            kind[where & dash & (np.abs(lateral - lane * self.lane_width) < _LINE_HALF_WIDTH)] = WHITE_PAINT


@lru_cache(maxsize=4)
def surface_raster(lattice: RoadLattice) -> tuple[np.ndarray, float]:
    """(n * n,) uint8 ground kinds of one lattice period [0, block)^2 (row = y) and its cells per metre.

    The ground pattern repeats every block in x and in y, so one period rasterised once serves every lookup;
    built on first use per process and lattice (about a second).
    """
    n = int(round(lattice.block / _SURFACE_CELL))
    centres = (np.arange(n) + 0.5) * (lattice.block / n)
    raster = np.empty((n, n), dtype=np.uint8)
    for r0 in range(0, n, 256):  # row chunks keep the temporaries small
        x, y = np.meshgrid(centres, centres[r0:r0 + 256])
        raster[r0:r0 + 256] = lattice.surface_exact(x, y)
    return raster.ravel(), n / lattice.block
