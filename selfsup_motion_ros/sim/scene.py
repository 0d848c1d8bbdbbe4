"""The scene generator: a time-ordered stream of everything a recorded nuScenes-like drive contains.

``simulate_scene`` yields ``SceneEvent(stamp_ns, data)`` in stamp order, where data is one of

| data | when |
| --- | --- |
| ``StaticTransforms`` (base_link -> lidar_top and each camera optical frame) | once, first, at the scene start |
| ``EgoPose`` (map -> base_link) | at every sensor stamp, just before that sensor's data |
| ``core.types.Sweep`` (frame lidar_top, with ring) then ``core.types.BoxSet`` (frame map) | every sweep |
| ``core.types.CameraCalibration`` then ``core.types.CameraFrame`` (frame = camera name) | every camera frame |

It knows nothing of bags or ROS messages (``data/simulated.py`` writes bags). The same config, seed and duration
give the same stream whatever the number of worker processes: each sweep draws its noise from its own seeded stream.
With ``sim.realism`` (``sim/realism.py``) images are stamped later than their exposure, read out row by row, seen
through a distorting lens and exposed unevenly, and the ego poses carry localisation noise; the stream stays in
stamp order.
"""

from __future__ import annotations

import heapq
import itertools
import multiprocessing
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from selfsup_motion_ros.core.types import NS_PER_S, BoxSet, CameraCalibration, CameraFrame, Sweep
from selfsup_motion_ros.sim.config import SimConfig
from selfsup_motion_ros.sim.layout import generate_world
from selfsup_motion_ros.sim.lidar import LidarReturns
from selfsup_motion_ros.sim.realism import (
    apply_gain, camera_stamp_offset_s, distort, exposure_gain, noisy_pose, render_rolling_shutter,
)
from selfsup_motion_ros.sim.rig import LIDAR, Rig, SensorStamp
from selfsup_motion_ros.sim.roads import surface_raster
from selfsup_motion_ros.sim.world import World

_LIDAR_STREAM = 1  # seed-sequence key of the LiDAR noise streams


@dataclass(frozen=True)
class EgoPose:
    """The ego pose at ``stamp_ns``: (4, 4) T_map_base."""

    stamp_ns: int
    T_map_base: np.ndarray


@dataclass(frozen=True)
class StaticTransforms:
    """Sensor extrinsics: child frame -> (4, 4) T_base_child, valid for the whole scene."""

    stamp_ns: int
    extrinsics: dict[str, np.ndarray]


@dataclass(frozen=True)
class SceneEvent:
    """One item of the stream at ``stamp_ns``; ``data`` is Sweep, BoxSet, CameraCalibration, CameraFrame, EgoPose or
    StaticTransforms."""

    stamp_ns: int
    data: Sweep | BoxSet | CameraCalibration | CameraFrame | EgoPose | StaticTransforms


def lidar_rng(seed: int, index: int) -> np.random.Generator:
    """The noise stream of sweep ``index`` of scene ``seed``."""
    return np.random.default_rng([int(seed), _LIDAR_STREAM, int(index)])


def cast_sweep(world: World, rig: Rig, index: int) -> LidarReturns:
    """Sweep ``index`` of the scene (points, rings and the object hit by each ray), as simulate_scene makes it."""
    t = index / rig.config.lidar.rate_hz
    return rig.lidar.cast(world, t, lidar_rng(world.seed, index))


# Worker state: set once per worker process by its initializer, so jobs carry only a SensorStamp.
_STATE: dict[str, Any] = {}


def _init_worker(world: World, rig: Rig) -> None:
    _STATE["world"], _STATE["rig"] = world, rig
    surface_raster(world.roads)  # the ground raster every camera frame samples, built once per process


def _acquire(item: SensorStamp) -> tuple[SensorStamp, Any]:
    world, rig = _STATE["world"], _STATE["rig"]
    if item.sensor == LIDAR:
        returns = rig.lidar.cast(world, item.t, lidar_rng(world.seed, item.index))
        return item, (returns.points, returns.ring)
    realism = rig.config.realism
    image = render_rolling_shutter(rig.cameras[item.sensor], world, item.t, readout_s=realism.rolling_shutter,
                                   bands=realism.rolling_shutter_bands)
    image = apply_gain(image, exposure_gain(realism, seed=world.seed, camera_index=rig.camera_index[item.sensor],
                                            frame_index=item.index))
    if realism.distorted:
        image = distort(image, rig.distortion_maps(item.sensor))
    return item, image


def _events(world: World, rig: Rig, item: SensorStamp, payload: Any) -> Iterator[SceneEvent]:
    realism = rig.config.realism
    stamp, t = item.stamp_ns, item.t
    if item.sensor != LIDAR:  # an image stamped later than its exposure: its pose is the one at its stamp
        offset = camera_stamp_offset_s(realism, seed=world.seed, camera_index=rig.camera_index[item.sensor],
                                       frame_index=item.index)
        offset = max(offset, -t)  # the world starts at 0
        stamp, t = stamp + round(offset * NS_PER_S), t + offset
    pose = noisy_pose(realism, world.ego_pose(t), seed=world.seed, stamp_ns=stamp)
    yield SceneEvent(stamp, EgoPose(stamp, pose))
    if item.sensor == LIDAR:
        points, ring = payload
        yield SceneEvent(stamp, Sweep(stamp_ns=stamp, frame_id=rig.config.lidar.frame_id, points=points, ring=ring))
        yield SceneEvent(stamp, world.box_set(item.t, stamp_ns=stamp))
    else:
        yield SceneEvent(stamp, rig.calibrations[item.sensor])
        yield SceneEvent(stamp, CameraFrame(stamp_ns=stamp, camera=item.sensor,
                                            frame_id=rig.calibrations[item.sensor].frame_id, image=payload))


def _in_stamp_order(events: Iterable[SceneEvent], *, max_shift_ns: int) -> Iterator[SceneEvent]:
    """``events`` whose stamps may be up to ``max_shift_ns`` from their place in the schedule, in stamp order
    (ties keep their order: a pose before its sensor's data)."""
    if max_shift_ns == 0:
        yield from events
        return
    heap: list[tuple[int, int, SceneEvent]] = []
    for order, event in zip(itertools.count(), events):
        heapq.heappush(heap, (event.stamp_ns, order, event))
        while heap and heap[0][0] < event.stamp_ns - 2 * max_shift_ns:
            yield heapq.heappop(heap)[2]
    while heap:
        yield heapq.heappop(heap)[2]


def simulate_scene(config: SimConfig, *, seed: int, duration_s: float, workers: int = 1) -> Iterator[SceneEvent]:
    """Generate scene ``seed`` for ``duration_s`` seconds as a time-ordered stream of SceneEvents.

    Args:
        config: the ``sim`` config section.
        seed: non-negative integer; the same seed gives the same world, sensor data and noise.
        duration_s: scene length [s]; sensors fire in [0, duration_s).
        workers: processes that cast sweeps and render images (1 = in this process); results keep stamp order.
    """
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    world = generate_world(config, seed=seed, duration_s=duration_s)
    rig = Rig(config)
    yield SceneEvent(config.start_stamp_ns, StaticTransforms(config.start_stamp_ns, rig.extrinsics()))
    schedule = rig.schedule(duration_s)
    realism = config.realism
    max_shift_ns = round((abs(realism.camera_stamp_offset) + 5 * realism.camera_stamp_jitter) * NS_PER_S)
    if workers == 1:
        _init_worker(world, rig)
        acquired: Iterable[tuple[SensorStamp, Any]] = map(_acquire, schedule)
        yield from _in_stamp_order((e for pair in acquired for e in _events(world, rig, *pair)),
                                   max_shift_ns=max_shift_ns)
        return
    # Workers are spawned, never forked: a fork of a process that runs rclpy, torch or any other threads inherits
    # their locks and signal handlers, and such a worker can hang the pool at shutdown.
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(workers, initializer=_init_worker, initargs=(world, rig)) as pool:
        acquired = pool.imap(_acquire, schedule, chunksize=4)
        yield from _in_stamp_order((e for pair in acquired for e in _events(world, rig, *pair)),
                                   max_shift_ns=max_shift_ns)


def scene_size(config: SimConfig, duration_s: float) -> int:
    """Number of sensor acquisitions (sweeps + camera frames) simulate_scene makes: the length of a progress bar."""
    return len(Rig(config).schedule(duration_s))
