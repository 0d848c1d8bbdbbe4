"""Generate a world for a seed: the ego's route and speed profile, the static structure along it (buildings, walls,
poles, trees, parked vehicles, clutter) and moving actors (cars, trucks, buses, cyclists, pedestrians) placed near
where the ego is at a random time, so that every part of the scene is busy.

Actors never overlap the ego or each other: a candidate whose box comes within a margin of an accepted one at any
sampled time is rejected and another is drawn.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from selfsup_motion_ros.sim.config import SimConfig, WorldConfig
from selfsup_motion_ros.sim.materials import KIND_BY_NAME
from selfsup_motion_ros.sim.motion import Path, SpeedPhase, Track, integrate_speed, stack_tracks, track_on_path
from selfsup_motion_ros.sim.roads import RoadLattice
from selfsup_motion_ros.sim.terrain import Terrain
from selfsup_motion_ros.sim.world import Boxes, World

TIME_STEP = 0.01  # s, the tracks' time grid
_TIME_MARGIN = 0.5  # s simulated past the requested duration
_CHECK_EVERY = 20  # grid steps (0.2 s) between overlap checks
_ACTOR_MARGIN = 0.4  # m of clearance between actors (and the ego)
_STRUCTURE_RADIUS = 110.0  # m around the route within which structure is built
_ATTEMPTS_PER_ACTOR = 6


@dataclass
class _Objects:
    """Object table under construction; static boxes go with it."""

    instance_id: list[str] = field(default_factory=list)
    category: list[str] = field(default_factory=list)
    material: list[int] = field(default_factory=list)
    colour: list[tuple[int, int, int]] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)
    static_rows: list[tuple[float, float, float, float, float, float, float, int]] = field(default_factory=list)

    def add(self, kind_name: str, rng: np.random.Generator) -> int:
        kind = KIND_BY_NAME[kind_name]
        n = self.counts.get(kind_name, 0)
        self.counts[kind_name] = n + 1
        self.instance_id.append(f"{kind_name}_{n:04d}")
        self.category.append(kind.category)
        self.material.append(kind.material)
        base = np.array(kind.palette[int(rng.integers(len(kind.palette)))], dtype=np.float64)
        self.colour.append(tuple(int(c) for c in np.clip(base * rng.uniform(0.9, 1.1), 0, 255)))
        return len(self.instance_id) - 1

    def add_static(self, kind_name: str, rng: np.random.Generator, *, xy: tuple[float, float], yaw: float,
                   size: tuple[float, float, float], lift: float = 0.0) -> None:
        """A static box: centre xy [m], yaw [rad], (length, width, height) [m], bottom ``lift`` m above ground."""
        index = self.add(kind_name, rng)
        self.static_rows.append((xy[0], xy[1], yaw, size[0], size[1], size[2], lift, index))


def generate_world(config: SimConfig, *, seed: int, duration_s: float) -> World:
    """The world of scene ``seed`` lasting ``duration_s`` seconds; the same inputs give the same world."""
    if not duration_s > 0:
        raise ValueError(f"scene duration must be > 0 s, got {duration_s!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    rng = np.random.default_rng([int(seed), 0x51A])
    roads = RoadLattice.from_config(config.world)
    terrain = Terrain.generate(config.world, rng)
    times = np.arange(0.0, duration_s + _TIME_MARGIN + TIME_STEP / 2, TIME_STEP)
    ego = _ego_track(config, roads, times, rng)
    objects = _Objects()
    objects.add("ego", rng)
    route = ego.xy[::50]
    _build_blocks(objects, roads, route, rng)
    _build_streets(objects, config, roads, route, rng)
    static = _static_boxes(objects, terrain)
    tracks, sizes, indices = _spawn_actors(objects, config, roads, times, ego, rng)
    xy, yaw, speed = stack_tracks(tracks, len(times))
    return World(config=config, seed=int(seed), duration_s=float(duration_s), terrain=terrain, roads=roads,
                 times=times, ego=(ego.xy, ego.yaw, ego.speed), static=static, actors=(xy, yaw, speed),
                 actor_size=np.array(sizes, dtype=np.float64).reshape(-1, 3),
                 actor_index=np.array(indices, dtype=np.int64), instance_id=tuple(objects.instance_id),
                 category=tuple(objects.category), material=np.array(objects.material, dtype=np.int64),
                 colour=np.array(objects.colour, dtype=np.uint8).reshape(-1, 3))


def _ego_track(config: SimConfig, roads: RoadLattice, times: np.ndarray, rng: np.random.Generator) -> Track:
    ego = config.ego
    duration = float(times[-1])
    v0 = rng.uniform(ego.cruise_min, ego.max_speed)
    phases = []
    t = rng.uniform(1.0, 3.0)
    while t < duration:
        if rng.random() < 0.5 * ego.stop_rate:
            phases.append(SpeedPhase(t, 0.0))
            t += ego.max_speed / ego.decel + rng.uniform(*ego.stop_duration)
        phases.append(SpeedPhase(t, rng.uniform(ego.cruise_min, ego.max_speed)))
        t += rng.uniform(3.0, 7.0)
    speed, s = integrate_speed(times, v0=v0, phases=phases, accel=ego.accel, decel=ego.decel)
    start = np.array([rng.uniform(0.35, 0.65) * roads.block, -roads.lane_offset(ego.lane)])
    path = roads.route(start=start, direction=np.array([1.0, 0.0]), offset=roads.lane_offset(ego.lane),
                       length=s[-1] + 10.0, rng=rng, turn_probability=ego.turn_probability, turn_after=20.0)
    return track_on_path(path, speed, s)


def _near_route(route: np.ndarray, xy: np.ndarray, radius: float) -> bool:
    return bool(np.min(np.linalg.norm(route - np.asarray(xy), axis=1)) < radius)


def _build_blocks(objects: _Objects, roads: RoadLattice, route: np.ndarray, rng: np.random.Generator) -> None:
    lo = np.floor((route.min(axis=0) - _STRUCTURE_RADIUS) / roads.block).astype(int)
    hi = np.floor((route.max(axis=0) + _STRUCTURE_RADIUS) / roads.block).astype(int)
    for i in range(lo[0], hi[0] + 1):
        for j in range(lo[1], hi[1] + 1):
            centre = (np.array([i, j]) + 0.5) * roads.block
            if _near_route(route, centre, _STRUCTURE_RADIUS + roads.block / 2):
                _build_block(objects, roads, i, j, rng)


def _build_block(objects: _Objects, roads: RoadLattice, i: int, j: int, rng: np.random.Generator) -> None:
    edge = roads.sidewalk_outer + 0.5
    x0, x1 = i * roads.block + edge, (i + 1) * roads.block - edge
    y0, y1 = j * roads.block + edge, (j + 1) * roads.block - edge
    max_depth = min(20.0, (y1 - y0) / 2 - 1.0, (x1 - x0) / 2 - 1.0)
    open_block = rng.random() < 0.2
    # Sides as (start, unit direction along the frontage, inward normal, frontage length).
    sides = [
        (np.array([x0, y0]), np.array([1.0, 0.0]), np.array([0.0, 1.0]), x1 - x0),
        (np.array([x1, y1]), np.array([-1.0, 0.0]), np.array([0.0, -1.0]), x1 - x0),
        (np.array([x1, y0 + max_depth + 1]), np.array([0.0, 1.0]), np.array([-1.0, 0.0]),
         (y1 - y0) - 2 * (max_depth + 1)),
        (np.array([x0, y1 - max_depth - 1]), np.array([0.0, -1.0]), np.array([1.0, 0.0]),
         (y1 - y0) - 2 * (max_depth + 1)),
    ]
    for start, along, inward, length in sides:
        if open_block:
            _frontage_wall(objects, start, along, inward, length, rng)
        else:
            _frontage_buildings(objects, start, along, inward, length, max_depth, rng)


def _frontage_buildings(objects: _Objects, start: np.ndarray, along: np.ndarray, inward: np.ndarray,
                        length: float, max_depth: float, rng: np.random.Generator) -> None:
    pos = 0.0
    yaw = math.atan2(along[1], along[0])
    while pos < length - 6.0:
        width = min(rng.uniform(8.0, 26.0), length - pos)
        depth = rng.uniform(8.0, max_depth)
        height = rng.uniform(5.0, 26.0)
        setback = rng.uniform(0.0, 1.5)
        centre = start + (pos + width / 2) * along + (setback + depth / 2) * inward
        objects.add_static("building", rng, xy=(centre[0], centre[1]), yaw=yaw, size=(width, depth, height))
        pos += width
        gap = rng.uniform(2.0, 8.0) if rng.random() < 0.4 else 0.05
        if gap > 1.0 and rng.random() < 0.6:
            c = start + (pos + gap / 2) * along + 0.3 * inward
            objects.add_static("wall", rng, xy=(c[0], c[1]), yaw=yaw, size=(gap, 0.3, rng.uniform(1.2, 2.5)))
        pos += gap


def _frontage_wall(objects: _Objects, start: np.ndarray, along: np.ndarray, inward: np.ndarray, length: float,
                   rng: np.random.Generator) -> None:
    yaw = math.atan2(along[1], along[0])
    height = rng.uniform(1.0, 2.2)
    pos = 0.0
    while pos < length - 3.0:
        seg = min(rng.uniform(10.0, 25.0), length - pos)
        c = start + (pos + seg / 2) * along + 0.3 * inward
        objects.add_static("wall", rng, xy=(c[0], c[1]), yaw=yaw, size=(seg, 0.3, height))
        pos += seg + rng.uniform(3.0, 6.0)
    for _ in range(int(rng.integers(2, 6))):
        c = start + rng.uniform(3.0, length - 3.0) * along + rng.uniform(4.0, 12.0) * inward
        _tree(objects, (c[0], c[1]), rng)


def _tree(objects: _Objects, xy: tuple[float, float], rng: np.random.Generator) -> None:
    trunk_h = rng.uniform(2.3, 3.0)
    objects.add_static("trunk", rng, xy=xy, yaw=rng.uniform(0, np.pi), size=(0.4, 0.4, trunk_h))
    crown = rng.uniform(2.5, 4.0)
    objects.add_static("foliage", rng, xy=xy, yaw=rng.uniform(0, np.pi), size=(crown, crown, rng.uniform(2.0, 3.5)),
                       lift=trunk_h)


def _build_streets(objects: _Objects, config: SimConfig, roads: RoadLattice, route: np.ndarray,
                   rng: np.random.Generator) -> None:
    """Parked vehicles, cones and barriers in the parking strips; poles, trees and clutter on the sidewalks."""
    lo = np.floor((route.min(axis=0) - _STRUCTURE_RADIUS) / roads.block).astype(int)
    hi = np.floor((route.max(axis=0) + _STRUCTURE_RADIUS) / roads.block).astype(int) + 1
    for axis in (0, 1):
        for line in range(lo[1 - axis], hi[1 - axis] + 1):
            for k in range(lo[axis], hi[axis]):
                mid = np.zeros(2)
                mid[axis], mid[1 - axis] = (k + 0.5) * roads.block, line * roads.block
                if not _near_route(route, mid, _STRUCTURE_RADIUS):
                    continue
                for side in (1.0, -1.0):
                    _build_street_side(objects, config, roads, axis, line, k, side, rng)


def _street_point(axis: int, line: int, along: float, lateral: float, block: float) -> tuple[float, float]:
    p = [0.0, 0.0]
    p[axis], p[1 - axis] = along, line * block + lateral
    return p[0], p[1]


def _build_street_side(objects: _Objects, config: SimConfig, roads: RoadLattice, axis: int, line: int, k: int,
                       side: float, rng: np.random.Generator) -> None:
    world = config.world
    yaw = 0.0 if axis == 0 else math.pi / 2
    start = k * roads.block + roads.sidewalk_outer + 2.0
    end = (k + 1) * roads.block - roads.sidewalk_outer - 2.0
    pos = start
    while pos < end - 4.0:
        if rng.random() < world.parked_fill:
            kind = "truck" if rng.random() < 0.08 else "car"
            length = rng.uniform(6.0, 7.5) if kind == "truck" else rng.uniform(3.9, 4.9)
            if pos + length > end:
                break
            width, height = (2.3, rng.uniform(2.4, 3.0)) if kind == "truck" else (rng.uniform(1.75, 1.95),
                                                                                  rng.uniform(1.45, 1.7))
            lateral = side * (roads.parking_offset + rng.uniform(-0.1, 0.1))
            xy = _street_point(axis, line, pos + length / 2, lateral, roads.block)
            flip = math.pi if rng.random() < 0.5 else 0.0
            objects.add_static(kind, rng, xy=xy, yaw=yaw + flip + rng.uniform(-0.04, 0.04),
                               size=(length, width, height))
            pos += length + rng.uniform(0.8, 2.5)
        else:
            if rng.random() < 0.25:
                _gap_clutter(objects, roads, axis, line, pos, side, yaw, rng)
            pos += rng.uniform(5.0, 9.0)
    pos = start - 1.0 + rng.uniform(0.0, world.pole_spacing / 2)
    while pos < end + 1.0:
        xy = _street_point(axis, line, pos, side * (roads.curb + 0.35), roads.block)
        objects.add_static("pole", rng, xy=xy, yaw=yaw, size=(0.25, 0.25, rng.uniform(5.0, 8.0)))
        if rng.random() < 0.35:
            tree_xy = _street_point(axis, line, pos + world.pole_spacing / 2, side * (roads.curb + 1.0), roads.block)
            _tree(objects, tree_xy, rng)
        pos += world.pole_spacing * rng.uniform(0.85, 1.15)
    n_clutter = rng.poisson(world.clutter_per_100m * (end - start) / 100.0)
    lateral = side * (roads.sidewalk_outer - 0.45)
    for along in np.sort(rng.uniform(start, end, size=n_clutter)):
        kind = "rack" if rng.random() < 0.5 else "bin"
        size = (2.5, 0.6, 1.0) if kind == "rack" else (0.6, 0.6, 1.1)
        objects.add_static(kind, rng, xy=_street_point(axis, line, along, lateral, roads.block), yaw=yaw, size=size)


def _gap_clutter(objects: _Objects, roads: RoadLattice, axis: int, line: int, pos: float, side: float, yaw: float,
                 rng: np.random.Generator) -> None:
    lateral = side * roads.parking_offset
    if rng.random() < 0.5:
        for n in range(int(rng.integers(2, 5))):
            xy = _street_point(axis, line, pos + 0.5 + 1.2 * n, lateral, roads.block)
            objects.add_static("cone", rng, xy=xy, yaw=0.0, size=(0.4, 0.4, 0.7))
    else:
        xy = _street_point(axis, line, pos + 1.5, lateral, roads.block)
        objects.add_static("barrier", rng, xy=xy, yaw=yaw, size=(2.0, 0.5, 1.0))


def _static_boxes(objects: _Objects, terrain: Terrain) -> Boxes:
    rows = np.array(objects.static_rows, dtype=np.float64).reshape(-1, 8)
    xy, yaw, size, lift = rows[:, :2], rows[:, 2], rows[:, 3:6], rows[:, 6]
    # Bottoms at the lowest ground under the footprint's corners, so that no box floats on a slope.
    c, s = np.cos(yaw), np.sin(yaw)
    bottoms = []
    for sx, sy in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
        dx, dy = sx * size[:, 0] / 2, sy * size[:, 1] / 2
        bottoms.append(terrain.height(xy[:, 0] + c * dx - s * dy, xy[:, 1] + s * dx + c * dy))
    bottom = np.minimum.reduce(bottoms) - 0.03 + lift
    centre = np.column_stack([xy, bottom + size[:, 2] / 2])
    return Boxes(centre=centre, yaw=yaw, size=size, velocity=np.zeros_like(centre),
                 index=rows[:, 7].astype(np.int64))


def _speed_pattern(kind: str, times: np.ndarray, rng: np.random.Generator, *,
                   world: WorldConfig) -> tuple[np.ndarray, np.ndarray]:
    """Speed (T,) and distance (T,) of one actor: constant, accelerating, stopping, stop-and-go or standing, at
    speeds from its kind's ``world.<kind>_speed`` range."""
    duration = float(times[-1])
    lo, hi = getattr(world, f"{kind}_speed")
    u = rng.random()
    t_change = rng.uniform(0.1, 0.8) * duration
    accel, decel = (0.8, 1.5) if kind == "pedestrian" else (2.5, 3.5)
    if u < 0.45:
        v0, phases = rng.uniform(lo, hi), []
    elif u < 0.6:
        v0, phases = rng.uniform(0.0, lo / 2), [SpeedPhase(t_change, rng.uniform((lo + hi) / 2, hi))]
    elif u < 0.75:
        v0, phases = rng.uniform((lo + hi) / 2, hi), [SpeedPhase(t_change, 0.0)]
    elif u < 0.87:
        v0 = rng.uniform(lo, hi)
        phases = [SpeedPhase(t_change, 0.0), SpeedPhase(t_change + rng.uniform(3.0, 6.0), rng.uniform(lo, hi))]
    else:
        v0, phases = (0.0, []) if kind == "pedestrian" or rng.random() < 0.5 else (rng.uniform(1.0, 4.5), [])
    return integrate_speed(times, v0=v0, phases=phases, accel=accel, decel=decel)


def _actor_size(kind: str, rng: np.random.Generator) -> tuple[float, float, float]:
    if kind == "car":
        return rng.uniform(3.9, 4.9), rng.uniform(1.75, 2.0), rng.uniform(1.45, 1.75)
    if kind == "truck":
        return rng.uniform(6.5, 10.0), rng.uniform(2.3, 2.55), rng.uniform(2.8, 3.6)
    if kind == "bus":
        return rng.uniform(10.5, 12.0), 2.55, rng.uniform(3.0, 3.3)
    if kind == "cyclist":
        return 1.8, 0.6, rng.uniform(1.6, 1.8)
    return rng.uniform(0.55, 0.75), rng.uniform(0.55, 0.7), rng.uniform(1.55, 1.9)


def _spawn_actors(objects: _Objects, config: SimConfig, roads: RoadLattice, times: np.ndarray, ego: Track,
                  rng: np.random.Generator) -> tuple[list[Track], list[tuple[float, float, float]], list[int]]:
    world, duration = config.world, float(times[-1])
    scale = duration / 10.0
    wanted = (["car"] * round(world.cars * scale) + ["truck"] * round(world.trucks * scale)
              + ["cyclist"] * round(world.cyclists * scale) + ["pedestrian"] * round(world.pedestrians * scale))
    checks = slice(None, None, _CHECK_EVERY)
    ego_size = np.array(config.ego.size)
    ego_centre = ego.xy + config.ego.box_offset_x * np.stack([np.cos(ego.yaw), np.sin(ego.yaw)], axis=1)
    occupied = (ego_centre[checks][:, None], ego.yaw[checks][:, None], (ego_size[:2] / 2 + _ACTOR_MARGIN)[None])
    tracks, sizes, indices = [], [], []
    for kind in wanted:
        for _attempt in range(_ATTEMPTS_PER_ACTOR):
            actual = "bus" if kind == "truck" and rng.random() < 0.3 else kind
            speed, s = _speed_pattern(actual, times, rng, world=world)
            size = _actor_size(actual, rng)
            track = _place_actor(actual, roads, times, ego, speed, s, rng, config.world.spawn_radius)
            half = np.array(size[:2]) / 2 + _ACTOR_MARGIN / 2
            if _overlap(track.xy[checks][:, None], track.yaw[checks][:, None], half, *occupied).any():
                continue
            occupied = (np.concatenate([occupied[0], track.xy[checks][:, None]], axis=1),
                        np.concatenate([occupied[1], track.yaw[checks][:, None]], axis=1),
                        np.concatenate([occupied[2], half[None]]))
            tracks.append(track)
            sizes.append(size)
            indices.append(objects.add(actual, rng))
            break
    return tracks, sizes, indices


def _place_actor(kind: str, roads: RoadLattice, times: np.ndarray, ego: Track, speed: np.ndarray, s: np.ndarray,
                 rng: np.random.Generator, radius: float) -> Track:
    """A track that passes near where the ego is at a random spawn time."""
    i_spawn = int(rng.integers(len(times)))
    angle, dist = rng.uniform(0, 2 * np.pi), radius * np.sqrt(rng.random())
    near = ego.xy[i_spawn] + dist * np.array([np.cos(angle), np.sin(angle)])
    if kind == "pedestrian" and rng.random() < 0.3:
        return _crossing_track(roads, near, speed, s, i_spawn, rng)
    road_dir, _ = roads.snap(near)
    direction = road_dir * (1.0 if rng.random() < 0.5 else -1.0)
    axis = 0 if road_dir[0] != 0 else 1
    centre = near.copy()
    centre[1 - axis] = round(near[1 - axis] / roads.block) * roads.block
    if kind == "pedestrian":
        offset = (roads.curb + rng.uniform(1.8, 3.0)) * (1.0 if rng.random() < 0.5 else -1.0)
    elif kind == "cyclist":
        offset = roads.bike_offset
    else:
        offset = roads.lane_offset(int(rng.integers(roads.lanes)))
    right = np.array([direction[1], -direction[0]])
    at_spawn = centre + offset * right
    back = at_spawn - s[i_spawn] * direction
    if kind == "pedestrian":
        path = Path.from_polyline(np.array([back, back + (s[-1] + 5.0) * direction]))
    else:
        turn_p = 0.2 if kind == "cyclist" else 0.35
        path = roads.route(start=back, direction=direction, offset=offset, length=s[-1] + 10.0, rng=rng,
                           turn_probability=turn_p, turn_after=s[i_spawn] + 5.0)
    return track_on_path(path, speed, s)


def _crossing_track(roads: RoadLattice, near: np.ndarray, speed: np.ndarray, s: np.ndarray, i_spawn: int,
                    rng: np.random.Generator) -> Track:
    """A pedestrian crossing a road on a zebra next to the intersection nearest ``near``, then walking on."""
    corner = np.round(near / roads.block) * roads.block
    axis = int(rng.integers(2))
    arm = 1.0 if rng.random() < 0.5 else -1.0
    across = np.zeros(2)
    across[1 - axis] = 1.0 if rng.random() < 0.5 else -1.0
    mid = corner.copy()
    mid[axis] += arm * (roads.curb + 2.0)
    start = mid - across * (roads.curb + 2.5)
    # Walk distance on the zebra at the spawn time, so that the crossing happens while the ego is near.
    back = start + (rng.uniform(0.0, 2 * (roads.curb + 2.5)) - s[i_spawn]) * across
    path = Path.from_polyline(np.array([back, back + (s[-1] + 5.0) * across]))
    return track_on_path(path, speed, s)


def _overlap(c1: np.ndarray, yaw1: np.ndarray, half1: np.ndarray, c2: np.ndarray, yaw2: np.ndarray,
             half2: np.ndarray) -> np.ndarray:
    """(S, K) whether rectangle 1 overlaps each of K rectangles at each of S instants (separating axis test).

    c1: (S, 1, 2), yaw1: (S, 1), half1: (2,) half length and width [m]; c2: (S, K, 2), yaw2: (S, K), half2: (K, 2).
    """
    frames = [(np.cos(y), np.sin(y)) for y in (yaw1, yaw2)]
    axes = [(c, s) for c, s in frames] + [(-s, c) for c, s in frames]
    dx, dy = c2[..., 0] - c1[..., 0], c2[..., 1] - c1[..., 1]
    (c1x, s1x), (c2x, s2x) = frames
    separated = np.zeros(np.broadcast_shapes(yaw1.shape, yaw2.shape), dtype=bool)
    for ax, ay in axes:
        r1 = half1[0] * np.abs(c1x * ax + s1x * ay) + half1[1] * np.abs(-s1x * ax + c1x * ay)
        r2 = half2[:, 0] * np.abs(c2x * ax + s2x * ay) + half2[:, 1] * np.abs(-s2x * ax + c2x * ay)
        separated |= np.abs(dx * ax + dy * ay) > r1 + r2
    return ~separated
