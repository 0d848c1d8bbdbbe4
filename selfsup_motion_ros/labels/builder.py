"""Streaming window builder: sweeps, camera frames, calibrations and poses in arrival order in, labelled windows out.

The same builder serves a bag reader and live topics. Windows start every ``window.stride`` seconds at a sweep (the
current frame); a window is complete once the sweeps of all its frames (up to t + horizon) and, for each frame sweep,
both camera frames of every camera's pair (the one nearest the sweep and the next one) have arrived — or the time to
wait for them (``camera_timeout``) has passed, when a camera is left out and counted.

Skip policy (counted in ``BuilderStats``): when more than ``window.max_backlog`` due windows (their data has normally
all arrived) wait for labelling, i.e. labelling cannot keep up with live data, the oldest are dropped and the newest
kept, because online training wants fresh data and a window's inputs expire anyway. Sweeps already labelled are
cached, so a sweep shared by successive windows (their -0.5 / +0.5 / +1.0 s frames) is labelled once. A window whose frame sweep never came, or whose ego pose cannot
be looked up, is dropped; a camera without camera info, with a bad image or without poses is left out of a sweep.

Threads: the ``add_*`` methods may be called from transport threads while one thread calls ``process()``; labelling
runs outside the builder's lock. (The pose source must be safe for that itself.)

Memory is bounded: sweeps, images and labels older than the oldest pending window's look-back are dropped, and hard
caps (``max_sweeps``, ``max_frames_per_camera``) hold even when time stops advancing.
"""

from __future__ import annotations

import bisect
import logging
import threading
from collections import deque
from dataclasses import dataclass, field
from typing import Callable, Protocol

import numpy as np

from selfsup_motion_ros.core.bev import GridConfig
from selfsup_motion_ros.core.geometry import invert_se3, transform_points
from selfsup_motion_ros.core.pose_buffer import PoseBuffer
from selfsup_motion_ros.core.pose_gate import PoseGate
from selfsup_motion_ros.core.reduction import reduced_calibration
from selfsup_motion_ros.core.types import (CameraCalibration, CameraFrame, NS_PER_S, Sweep,
                                          check_size_matches_calibration)
from selfsup_motion_ros.labels.config import LabelsConfig
from selfsup_motion_ros.labels.ego_flow import CameraPair
from selfsup_motion_ros.labels.pipeline import SweepLabeler, SweepLabels
from selfsup_motion_ros.labels.rectify import Rectifier
from selfsup_motion_ros.labels.window import LabelledWindow

log = logging.getLogger(__name__)


class PoseLookup(Protocol):
    """What the builder needs of a pose source (``core.pose_buffer.PoseBuffer`` is one)."""

    def lookup(self, target_frame: str, source_frame: str, stamp_ns: int) -> np.ndarray:
        """(4, 4) T_target_source at ``stamp_ns``; raises ValueError (e.g. TransformLookupError) if unknown."""
        ...


POSE_WAIT_S = 1.0  # data time a sweep or image waits for /tf to reach its stamp [s]
_RATE_STEP_S = 0.01  # half-step of the camera pose's time derivative [s]: a few /tf samples at 90 Hz

@dataclass
class BuilderStats:
    """Counters of what the builder did and skipped."""

    sweeps: int = 0
    camera_frames: int = 0
    windows: int = 0
    sweeps_labelled: int = 0
    skipped_backlog: int = 0
    skipped_missing_sweep: int = 0
    skipped_missing_pose: int = 0
    camera_missing_info: int = 0
    camera_missing_frames: int = 0
    camera_missing_pose: int = 0
    camera_bad_frame: int = 0
    camera_future_stamp: int = 0
    camera_duplicate_frame: int = 0
    dropped_buffer_full: int = 0
    time_jumps: int = 0
    sweeps_out_of_order: int = 0
    last_problem: str = ""

    def skipped(self) -> int:
        """Windows dropped for any reason."""
        return self.skipped_backlog + self.skipped_missing_sweep + self.skipped_missing_pose


@dataclass
class PreparedSweep:
    """A sweep in its own ego frame (base_link at its stamp), cropped, ego vehicle removed.

    Attributes:
        points: (N, 4) float32; T_map_base: (4, 4) ego pose; lidar_origin: (3,) LiDAR position [m].
        labels: set once the sweep is labelled.
    """

    stamp_ns: int
    points: np.ndarray
    T_map_base: np.ndarray
    lidar_origin: np.ndarray
    labels: SweepLabels | None = None


@dataclass
class _Job:
    """A sweep to label with its camera pairs."""

    prepared: PreparedSweep
    pairs: list[CameraPair]


@dataclass
class _Pending:
    """A window waiting for its frames: its current sweep stamp and, once known, its sweeps' stamps."""

    stamp_ns: int
    frame_stamps: list[int | None] = field(default_factory=list)
    input_stamps: list[int | None] = field(default_factory=list)


class WindowBuilder:
    """Turns a time-ordered stream of sensor data into ``LabelledWindow``s.

    Args:
        config: the ``labels`` section; grid: the BEV grid (crop, pillar cells).
        poses: pose lookups (map -> base_link over time, base_link -> sensors static).
        labeler: labels one sweep; built from ``config`` when omitted.
        cameras: the cameras to wait for; default: every camera that has sent a frame or camera info.
        map_frame, base_frame: frame names of the ego pose.
        on_sweep_labelled: called with each sweep right after labelling, with per-camera intermediates in
            ``labels.debug`` (pictures, quality reports); they are dropped afterwards to bound memory.
    """

    def __init__(self, *, config: LabelsConfig, grid: GridConfig, poses: PoseLookup,
                 labeler: SweepLabeler | None = None, cameras: tuple[str, ...] | None = None,
                 map_frame: str = "map", base_frame: str = "base_link",
                 on_sweep_labelled: Callable[[PreparedSweep], None] | None = None) -> None:
        self.on_sweep_labelled = on_sweep_labelled
        self.config = config
        self.grid = grid
        self.poses = poses
        self.labeler = labeler if labeler is not None else SweepLabeler(config, grid)
        self.cameras = cameras
        self.map_frame, self.base_frame = map_frame, base_frame
        self.stats = BuilderStats()
        self._w = config.window
        self._lock = threading.RLock()
        self._flushed: list[LabelledWindow] = []  # windows completed at a time jump, returned by the next process()
        self.reset()

    def reset(self) -> None:
        """Forget all buffered data (after a time jump); counters stay."""
        self._sweeps: dict[int, Sweep] = {}
        self._prepared: dict[int, PreparedSweep] = {}
        self._frames: dict[str, list[CameraFrame]] = {}
        self._calibrations: dict[str, CameraCalibration] = {}
        self._rectifier = Rectifier()  # images of a distorting lens -> pinhole images of K
        # camera -> (its calibration, a reduction, the calibration of its images shrunk so): made once per change
        self._reduced: dict[str, tuple[CameraCalibration, int, CameraCalibration]] = {}
        self._pending: deque[_Pending] = deque()
        self._last_keyframe: int | None = None
        self._newest_sweep_ns: int | None = None
        self._now = 0

    # -- input ---------------------------------------------------------------------------------------------------

    def pose_gate(self, poses: PoseBuffer) -> PoseGate:
        """The gate that feeds this builder (``poses`` is the buffer the builder looks poses up in): sensor data
        waits until /tf covers its stamp or ``POSE_WAIT_S`` of newer data went by without it (the builder then
        counts it as missing its pose); at a time jump the builder completes the old pass (``time_jump``). The
        window's caps bound what waits, even if time stops."""
        w = self._w
        cameras = len(self.cameras) if self.cameras is not None else 1
        return PoseGate(poses, target_frame=self.map_frame, source_frame=self.base_frame, release=self.add,
                        wait_s=POSE_WAIT_S, capacity=w.max_sweeps + cameras * w.max_frames_per_camera,
                        on_time_jump=self.time_jump)

    def add(self, kind: str, item: Sweep | CameraFrame | CameraCalibration) -> None:
        """Add one input by kind: ``sweep``, ``frame`` (a camera frame) or ``calibration``."""
        if kind == "sweep":
            self.add_sweep(item)
        elif kind == "frame":
            self.add_camera_frame(item)
        elif kind == "calibration":
            self.add_calibration(item)
        else:
            raise ValueError(f"builder input kind must be sweep, frame or calibration, got {kind!r}")

    def add_sweep(self, sweep: Sweep) -> None:
        """Buffer a sweep; every ``window.stride`` seconds one becomes the current frame of a new window.

        A sweep older than the newest one within a pass is dropped and counted (``sweeps_out_of_order``): a time
        jump (a looping bag) is announced by the pose gate (``time_jump``), not guessed from one sweep."""
        with self._lock:
            if self._newest_sweep_ns is not None and int(sweep.stamp_ns) < self._newest_sweep_ns:
                self.stats.sweeps_out_of_order += 1
                self._problem(f"sweep stamp {sweep.stamp_ns} ns is older than the newest {self._newest_sweep_ns} "
                              f"ns; dropped")
                return
            self._add_sweep(sweep)

    def time_jump(self) -> None:
        """A time jump (the pose gate's listener; the poses of the old pass are still there): first complete what
        the data of the old pass allows, as at the end of a stream (``process`` returns those windows next), then
        start over with the calibrations kept: a short pass would otherwise lose every window still in labelling
        at each jump."""
        completed = self.finish()  # before touching self._flushed: process() swaps that list out
        self._flushed.extend(completed)
        with self._lock:
            self.stats.time_jumps += 1
            calibrations = self._calibrations
            self.reset()
            self._calibrations = calibrations

    def _add_sweep(self, sweep: Sweep) -> None:
        stamp = int(sweep.stamp_ns)
        self._newest_sweep_ns = stamp if self._newest_sweep_ns is None else max(self._newest_sweep_ns, stamp)
        self.stats.sweeps += 1
        self._sweeps[stamp] = sweep
        self._advance(stamp)
        stride_ns = self._w.stride * NS_PER_S
        if self._last_keyframe is None or stamp >= self._last_keyframe + stride_ns - self._w.sweep_tolerance * NS_PER_S:
            self._last_keyframe = stamp
            self._pending.append(_Pending(stamp))
        while len(self._sweeps) > self._w.max_sweeps:
            del self._sweeps[min(self._sweeps)]
            self.stats.dropped_buffer_full += 1

    def add_camera_frame(self, frame: CameraFrame) -> None:
        """Buffer a camera image (kept sorted by stamp)."""
        with self._lock:
            self._add_camera_frame(frame)

    def _add_camera_frame(self, frame: CameraFrame) -> None:
        self.stats.camera_frames += 1
        lead_ns = self._w.max_camera_lead * NS_PER_S
        if self._sweeps and frame.stamp_ns > max(self._sweeps) + lead_ns:
            self.stats.camera_future_stamp += 1
            self._problem(f"camera {frame.camera} frame at {frame.stamp_ns} ns is "
                          f"{(frame.stamp_ns - max(self._sweeps)) / NS_PER_S:.1f} s ahead of the newest sweep; "
                          f"rejected (labels.window.max_camera_lead {self._w.max_camera_lead} s)")
            return
        frames = self._frames.setdefault(frame.camera, [])
        at = bisect.bisect_left(frames, frame.stamp_ns, key=lambda f: f.stamp_ns)
        if at < len(frames) and frames[at].stamp_ns == frame.stamp_ns:
            # A re-sent frame: paired with its twin it would be a flow over zero time and drop the camera.
            self.stats.camera_duplicate_frame += 1
            return
        frames.insert(at, frame)
        if len(frames) > self._w.max_frames_per_camera:
            del frames[0]
            self.stats.dropped_buffer_full += 1
        self._advance(int(frame.stamp_ns))

    def add_calibration(self, calibration: CameraCalibration) -> None:
        """Set (or replace) a camera's intrinsics."""
        with self._lock:
            self._calibrations[calibration.camera] = calibration

    def _advance(self, stamp_ns: int) -> None:
        self._now = max(self._now, stamp_ns)

    def _problem(self, message: str) -> None:
        self.stats.last_problem = message
        log.warning(message)

    # -- window completion ---------------------------------------------------------------------------------------

    def _nearest_sweep(self, stamp_ns: float) -> int | None | bool:
        """Stamp of the sweep nearest ``stamp_ns`` within tolerance; None if it may still come; False if it never
        will."""
        tol = self._w.sweep_tolerance * NS_PER_S
        candidates = [s for s in self._sweeps if abs(s - stamp_ns) <= tol]
        if self._now < stamp_ns + tol:
            return None
        if not candidates:
            return False
        return min(candidates, key=lambda s: abs(s - stamp_ns))

    def _resolve(self, pending: _Pending) -> bool | None:
        """Fill the window's sweep stamps; True when all known, None if waiting, False if a sweep is missing."""
        offsets = list(self._w.frame_offsets) + list(self._w.input_offsets)
        stamps = []
        for offset in offsets:
            found = self._nearest_sweep(pending.stamp_ns + offset * NS_PER_S)
            if found is None:
                return None
            if found is False:
                return False
            stamps.append(found)
        n = len(self._w.frame_offsets)
        pending.frame_stamps, pending.input_stamps = stamps[:n], stamps[n:]
        return True

    def _expected_cameras(self) -> list[str]:
        if self.cameras is not None:
            return list(self.cameras)
        return sorted(set(self._frames) | set(self._calibrations))

    def _camera_pair_frames(self, camera: str, stamp_ns: int) -> tuple[CameraFrame, CameraFrame] | None | bool:
        """The camera's frame nearest the sweep and the next one; None while waiting, False if not coming."""
        frames = self._frames.get(camera, [])
        tol = self._w.camera_tolerance * NS_PER_S
        timed_out = self._now > stamp_ns + self._w.camera_timeout * NS_PER_S
        stamps = [self._exposure_ns(f) for f in frames]
        i = bisect.bisect_left(stamps, stamp_ns)
        after = [j for j in (i, i + 1) if j < len(frames)]
        if not after and not timed_out:
            return None
        near = [j for j in (i - 1, i) if 0 <= j < len(frames) and abs(stamps[j] - stamp_ns) <= tol]
        if not near:
            return False if (timed_out or (after and stamps[after[0]] > stamp_ns + tol)) else None
        first = min(near, key=lambda j: abs(stamps[j] - stamp_ns))
        if first + 1 < len(frames):
            return frames[first], frames[first + 1]
        return False if timed_out else None

    def _prepare(self, stamp_ns: int) -> PreparedSweep | None:
        """Sweep in its ego frame, cropped (grid + label margin) and without the ego vehicle (box in base_link);
        None if no pose."""
        if stamp_ns in self._prepared:
            return self._prepared[stamp_ns]
        sweep = self._sweeps[stamp_ns]
        try:
            T_map_base = self.poses.lookup(self.map_frame, self.base_frame, stamp_ns)
            T_base_lidar = self.poses.lookup(self.base_frame, sweep.frame_id, stamp_ns)
        except ValueError as err:
            self._problem(f"sweep {stamp_ns}: no pose: {err}")
            return None
        points = transform_points(T_base_lidar, np.asarray(sweep.points, dtype=np.float32))
        m = self._w.label_margin
        g = self.grid
        x, y, z = points[:, 0], points[:, 1], points[:, 2]
        (ex0, ex1), (ey0, ey1) = self._w.ego_x_range, self._w.ego_y_range
        ego = (x >= ex0) & (x <= ex1) & (y >= ey0) & (y <= ey1)
        keep = ((x >= g.x_range[0] - m) & (x < g.x_range[1] + m) & (y >= g.y_range[0] - m) & (y < g.y_range[1] + m)
                & (z >= g.z_range[0]) & (z < g.z_range[1]))
        prepared = PreparedSweep(stamp_ns=stamp_ns, points=points[keep & ~ego], T_map_base=T_map_base,
                                 lidar_origin=T_base_lidar[:3, 3].copy())
        self._prepared[stamp_ns] = prepared
        return prepared

    def _camera_pairs(self, prepared: PreparedSweep) -> list[CameraPair] | None:
        """Every expected camera's pair for the sweep; None while one may still come."""
        pairs = []
        # one reduction for the rig's cameras (those with camera info so far: one whose info comes late changes it)
        expected = self._expected_cameras()
        reduction = self.config.flow.sweep_reduction([(c.width, c.height) for name, c in self._calibrations.items()
                                                      if name in expected])
        for camera in expected:
            frames = self._camera_pair_frames(camera, prepared.stamp_ns)
            if frames is None:
                return None
            calibration = self._calibrations.get(camera)
            if frames is False:
                self.stats.camera_missing_frames += 1
                continue
            if calibration is None:
                self.stats.camera_missing_info += 1
                self._problem(f"camera {camera}: no camera info, left out of sweep {prepared.stamp_ns}")
                continue
            pair = self._pair(camera, calibration, reduction, frames, prepared)
            if pair is not None:
                pairs.append(pair)
        return pairs

    def _reduced_calibration(self, calibration: CameraCalibration, reduction: int) -> CameraCalibration:
        made = self._reduced.get(calibration.camera)
        if made is None or made[0] is not calibration or made[1] != reduction:
            made = (calibration, reduction, reduced_calibration(calibration, reduction))
            self._reduced[calibration.camera] = made
        return made[2]

    def _pair(self, camera: str, calibration: CameraCalibration, reduction: int,
              frames: tuple[CameraFrame, CameraFrame], prepared: PreparedSweep) -> CameraPair | None:
        """The camera's pair of ``frames`` for the sweep, its images shrunk by ``reduction``."""
        f0, f1 = frames
        try:
            T_cams = [self._T_cam_ref(f, self._exposure_ns(f), prepared) for f in frames]
        except ValueError as err:
            self.stats.camera_missing_pose += 1
            self._problem(f"camera {camera}: no pose for sweep {prepared.stamp_ns}: {err}")
            return None
        for f in frames:  # the full size, which the shrunk one no longer tells apart (1919 and 1920 px: 960)
            try:
                if f.size is not None:
                    check_size_matches_calibration(*f.size, calibration)
            except ValueError as err:
                self.stats.camera_bad_frame += 1
                self._problem(f"camera {camera}: {err}; frame dropped")
                self._frames[camera].remove(f)  # it never fits: later sweeps pair its neighbours
                return None
        try:
            # frames are decoded here, the first time a window pairs them
            pixels = [f.pixels(reduction) for f in frames]
        except ValueError as err:
            self.stats.camera_bad_frame += 1
            self._problem(f"camera {camera}: {err}; frame dropped")
            self._drop_undecodable(camera, frames, reduction)  # later sweeps pair its neighbours
            return None
        calibration = self._reduced_calibration(calibration, reduction)
        try:
            images = [self._rectifier.rectify(calibration, image) for image in pixels]
            rates = [self._T_cam_rate(f, T, prepared) for f, T in zip(frames, T_cams)]
            # posed per row only where /tf gives both rates (always, but at the very ends of a recording)
            readout = self._w.rolling_shutter if all(r is not None for r in rates) else 0.0
            return CameraPair(calibration=Rectifier.rectified(calibration), image0=images[0], image1=images[1],
                              stamp0_ns=self._exposure_ns(f0), stamp1_ns=self._exposure_ns(f1),
                              T_cam0_ref=T_cams[0], T_cam1_ref=T_cams[1], T_cam0_rate=rates[0], T_cam1_rate=rates[1],
                              readout_s=readout, reduction=reduction)
        except ValueError as err:
            self.stats.camera_bad_frame += 1
            self._problem(str(err))
            return None

    def _T_cam_ref(self, frame: CameraFrame, stamp_ns: int, prepared: PreparedSweep) -> np.ndarray:
        return self.poses.lookup(frame.frame_id, self.map_frame, stamp_ns) @ prepared.T_map_base

    def _T_cam_rate(self, frame: CameraFrame, T_cam: np.ndarray, prepared: PreparedSweep) -> np.ndarray | None:
        """d T_cam_ref / dt at the frame's exposure [1/s] (``T_cam``: T_cam_ref there) by a central difference
        over the poses, one-sided at an end of /tf; None where /tf covers neither side."""
        stamp, step = self._exposure_ns(frame), round(_RATE_STEP_S * NS_PER_S)
        sides = []
        for offset in (-step, step):
            try:
                sides.append((offset / NS_PER_S, self._T_cam_ref(frame, stamp + offset, prepared)))
            except ValueError:
                continue
        if len(sides) == 2:
            return (sides[1][1] - sides[0][1]) / (2 * _RATE_STEP_S)
        if not sides:
            return None
        (dt, T), = sides
        return (T - T_cam) / dt

    def _exposure_ns(self, frame: CameraFrame) -> int:
        """When the frame was exposed: its stamp less the rig's ``camera_delay``."""
        return frame.stamp_ns - round(self._w.camera_delay * NS_PER_S)

    def _drop_undecodable(self, camera: str, frames: tuple[CameraFrame, ...], reduction: int) -> None:
        for frame in frames:
            try:
                frame.pixels(reduction)
            except ValueError:
                self._frames[camera].remove(frame)

    def _label(self, stamp_ns: int) -> bool | None | _Job:
        """State of one frame sweep's labels: True when labelled, None while waiting for images, False without a
        pose, or the labelling job to run."""
        prepared = self._prepare(stamp_ns)
        if prepared is None:
            return False
        if prepared.labels is not None:
            return True
        pairs = self._camera_pairs(prepared)
        if pairs is None:
            return None
        return _Job(prepared, pairs)

    def _run(self, job: _Job) -> None:
        """Label one sweep (outside the lock, so that data keeps arriving meanwhile)."""
        keep_debug = self.on_sweep_labelled is not None
        labels = self.labeler.label(job.prepared.points, job.pairs, lidar_origin=job.prepared.lidar_origin,
                                    keep_debug=keep_debug)
        with self._lock:
            job.prepared.labels = labels
            self.stats.sweeps_labelled += 1
        if self.on_sweep_labelled is not None:
            self.on_sweep_labelled(job.prepared)
            labels.debug = []

    def _due(self, pending: _Pending) -> bool:
        """The window's data has normally all arrived: its last sweep and that sweep's image pairs (the second image
        of a pair comes at most ~1.5 camera periods, about 3 camera tolerances, after the sweep)."""
        return self._now > pending.stamp_ns + (self._w.horizon + 3 * self._w.camera_tolerance) * NS_PER_S

    def _apply_backlog(self) -> None:
        complete = [p for p in self._pending if self._due(p)]
        for p in complete[:max(0, len(complete) - self._w.max_backlog)]:
            self._pending.remove(p)
            self.stats.skipped_backlog += 1

    def process(self) -> list[LabelledWindow]:
        """Label what has become ready and return the windows completed, oldest first.

        Call it from one thread; the ``add_*`` methods may be called from others meanwhile (labelling runs without
        the lock; the camera frames a window pairs are decoded under it), which is what lets the backlog policy see
        that labelling falls behind.
        """
        out, self._flushed = self._flushed, []
        while True:
            with self._lock:
                # emit what the last labelling completed before the backlog policy drops anything
                self._complete_windows(out)
                self._apply_backlog()
                job = self._complete_windows(out)
                if job is None:
                    self._prune()
                    return out
            self._run(job)

    def _complete_windows(self, out: list[LabelledWindow]) -> _Job | None:
        """Move completed windows (oldest first) to ``out``; the labelling job that the oldest waits for, if any."""
        while self._pending:
            state = self._try_window(self._pending[0])
            if isinstance(state, _Job):
                return state
            if state is None:
                return None
            self._pending.popleft()
            if state is not False:
                out.append(state)
                self.stats.windows += 1
        return None

    def finish(self) -> list[LabelledWindow]:
        """End of stream: complete what the data allows; the rest is counted as missing sweeps."""
        with self._lock:
            self._now = max(self._now, max(self._sweeps, default=0)) + int(
                (self._w.horizon + self._w.camera_timeout + 1.0) * NS_PER_S)
        windows = self.process()
        with self._lock:
            self.stats.skipped_missing_sweep += len(self._pending)
            self._pending.clear()
        return windows

    def _try_window(self, pending: _Pending) -> LabelledWindow | None | bool | _Job:
        resolved = self._resolve(pending)
        if resolved is None:
            return None
        if resolved is False:
            self.stats.skipped_missing_sweep += 1
            return False
        for stamp in pending.frame_stamps:
            state = self._label(stamp)
            if state is None or isinstance(state, _Job):
                return state
            if state is False:
                self.stats.skipped_missing_pose += 1
                return False
        inputs = [self._prepare(s) for s in pending.input_stamps]
        if any(p is None for p in inputs):
            self.stats.skipped_missing_pose += 1
            return False
        return self._assemble(pending, [self._prepared[s] for s in pending.frame_stamps], inputs)

    def _assemble(self, pending: _Pending, frames: list[PreparedSweep],
                  inputs: list[PreparedSweep]) -> LabelledWindow:
        """The window in the current ego frame, every sweep cropped to the grid there, the later loss frames to the
        grid grown by ``target_margin``."""
        T_base0_map = invert_se3(frames[0].T_map_base)
        grown = self.grid.grown(self._w.target_margin)

        def in_current(p: PreparedSweep, crop: GridConfig) -> tuple[np.ndarray, np.ndarray]:
            pts = transform_points(T_base0_map @ p.T_map_base, p.points) if p is not frames[0] else p.points
            keep = crop.in_crop(pts)
            return pts[keep], keep

        frame_points, frame_masks, pieces = [], [], None
        for p in frames:
            pts, keep = in_current(p, self.grid if p is frames[0] else grown)
            frame_points.append(pts)
            frame_masks.append(p.labels.mask[keep])
            if pieces is None:
                pieces = p.labels.pieces[keep]
        return LabelledWindow(
            stamp_ns=frames[0].stamp_ns,
            frame_offsets=np.asarray(self._w.frame_offsets, dtype=np.float64),
            frame_stamps_ns=np.array([p.stamp_ns for p in frames], dtype=np.int64),
            frame_points=frame_points,
            frame_masks=frame_masks,
            pieces=pieces,
            frame_poses=np.stack([p.T_map_base for p in frames]),
            input_offsets=np.asarray(self._w.input_offsets, dtype=np.float64),
            input_stamps_ns=np.array([p.stamp_ns for p in inputs], dtype=np.int64),
            input_points=[in_current(p, self.grid)[0] for p in inputs],
            input_poses=np.stack([p.T_map_base for p in inputs]),
        )

    def _prune(self) -> None:
        """Drop data no pending or future window can use."""
        oldest = self._pending[0].stamp_ns if self._pending else self._now
        keep_from = oldest + (self._w.lookback - self._w.sweep_tolerance) * NS_PER_S
        for stamp in [s for s in self._sweeps if s < keep_from]:
            del self._sweeps[stamp]
        for stamp in [s for s in self._prepared if s < keep_from]:
            del self._prepared[stamp]
        frame_from = oldest + (min(self._w.frame_offsets) - self._w.camera_tolerance - 0.2) * NS_PER_S
        for frames in self._frames.values():
            while frames and frames[0].stamp_ns < frame_from:
                del frames[0]
