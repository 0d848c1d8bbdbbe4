"""Motion of the ego and the actors: a path (dense polyline) travelled with a speed profile.

A speed profile is a list of (start time [s], target speed [m/s]) phases reached under acceleration limits, which
gives constant velocity, accelerating, stopping and stop-and-go motion; a path with arcs gives turning. Everything is
sampled on one fine time grid shared by the whole scene, so that a pose at any stamp is a cheap interpolation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

PATH_STEP = 0.25  # m between resampled path vertices: arcs of >= 5 m radius stay within 2 mm of the polyline


@dataclass(frozen=True)
class Path:
    """A planar path resampled every ``PATH_STEP`` metres.

    Attributes:
        xy: (M, 2) vertices in map [m]; s: (M,) arc length at each vertex [m]; heading: (M,) unwrapped tangent yaw
            [rad].
    """

    xy: np.ndarray
    s: np.ndarray
    heading: np.ndarray

    @staticmethod
    def from_polyline(points: np.ndarray) -> Path:
        """Resample an (M, 2) polyline (>= 2 distinct points, arcs already densely sampled) at ``PATH_STEP``."""
        pts = np.asarray(points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 2:
            raise ValueError(f"path polyline must be (M >= 2, 2), got shape {pts.shape}")
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        keep = np.r_[True, seg > 1e-9]
        pts = pts[keep]
        cum = np.r_[0.0, np.cumsum(seg[seg > 1e-9])]
        if cum[-1] <= 0:
            raise ValueError("path polyline has zero length")
        s = np.arange(0.0, cum[-1] + 1e-9, PATH_STEP)
        s = s if s[-1] == cum[-1] else np.r_[s, cum[-1]]
        xy = np.stack([np.interp(s, cum, pts[:, 0]), np.interp(s, cum, pts[:, 1])], axis=1)
        d = np.gradient(xy, s, axis=0)
        heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
        return Path(xy=xy, s=s, heading=heading)

    @property
    def length(self) -> float:
        return float(self.s[-1])

    def at(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(K, 2) position and (K,) heading at arc lengths s (K,); past the end the path continues straight."""
        s = np.asarray(s, dtype=np.float64)
        xy = np.stack([np.interp(s, self.s, self.xy[:, 0]), np.interp(s, self.s, self.xy[:, 1])], axis=-1)
        heading = np.interp(s, self.s, self.heading)
        beyond = np.clip(s - self.length, 0.0, None)
        xy = xy + beyond[..., None] * np.stack([np.cos(heading), np.sin(heading)], axis=-1)
        return xy, heading


@dataclass(frozen=True)
class SpeedPhase:
    """From ``start`` [s] on, the speed moves towards ``target`` [m/s] (>= 0) under the acceleration limits."""

    start: float
    target: float


def integrate_speed(times: np.ndarray, *, v0: float, phases: list[SpeedPhase], accel: float,
                    decel: float) -> tuple[np.ndarray, np.ndarray]:
    """Speed and travelled distance on a uniform time grid.

    Args:
        times: (T,) uniform grid [s], ascending.
        v0: speed at times[0] [m/s].
        phases: target-speed phases (any order); before the first the target is v0.
        accel, decel: acceleration and braking limits [m/s^2], > 0.

    Returns:
        speed (T,) [m/s] and distance s (T,) [m] with s[0] = 0 (trapezoidal integration of the speed).
    """
    if accel <= 0 or decel <= 0:
        raise ValueError(f"accel and decel must be > 0 m/s^2, got {(accel, decel)}")
    if v0 < 0 or any(p.target < 0 for p in phases):
        raise ValueError(f"speeds must be >= 0 m/s, got v0={v0} and targets {[p.target for p in phases]}")
    times = np.asarray(times, dtype=np.float64)
    dt = float(times[1] - times[0]) if len(times) > 1 else 0.0
    # Segments of constant target; within one the rate-limited speed is a clamped ramp, computed in closed form.
    starts = [1] + [max(1, int(np.searchsorted(times, p.start))) for p in sorted(phases, key=lambda p: p.start)]
    goals = [float(v0)] + [p.target for p in sorted(phases, key=lambda p: p.start)]
    ends = starts[1:] + [len(times)]
    speed = np.empty(len(times))
    speed[0] = v = float(v0)
    for i0, i1, goal in zip(starts, ends, goals):
        if i1 <= i0:
            continue
        steps = np.arange(1, i1 - i0 + 1) * dt
        speed[i0:i1] = v + np.clip(goal - v, -decel * steps, accel * steps)
        v = float(speed[i1 - 1])
    s = np.r_[0.0, np.cumsum(0.5 * (speed[1:] + speed[:-1]) * dt)]
    return speed, s


@dataclass(frozen=True)
class Track:
    """Planar motion sampled on the scene's time grid.

    Attributes:
        xy: (T, 2) position [m]; yaw: (T,) heading [rad], unwrapped; speed: (T,) [m/s] along the heading.
    """

    xy: np.ndarray
    yaw: np.ndarray
    speed: np.ndarray


def track_on_path(path: Path, speed: np.ndarray, s: np.ndarray) -> Track:
    """The Track of travelling ``path`` with distance s (T,) [m] from its start and speed (T,) [m/s]."""
    xy, heading = path.at(s)
    return Track(xy=xy, yaw=heading, speed=np.asarray(speed, dtype=np.float64))


def stack_tracks(tracks: list[Track], steps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(T, N, 2) xy, (T, N) yaw, (T, N) speed of N tracks of ``steps`` = T samples each (N may be 0)."""
    if not tracks:
        return np.zeros((steps, 0, 2)), np.zeros((steps, 0)), np.zeros((steps, 0))
    return (np.stack([tr.xy for tr in tracks], axis=1), np.stack([tr.yaw for tr in tracks], axis=1),
            np.stack([tr.speed for tr in tracks], axis=1))


def interpolate_stacked(stacked: tuple[np.ndarray, np.ndarray, np.ndarray], times: np.ndarray,
                        t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Interpolate ``stack_tracks`` output at time t [s] (clamped to the grid): xy (N, 2), yaw (N,), speed (N,)."""
    xy, yaw, speed = stacked
    if not times[0] - 1e-9 <= t <= times[-1] + 1e-9:
        raise ValueError(f"time {t} s is outside the simulated span [{times[0]}, {times[-1]}] s")
    dt = times[1] - times[0]
    f = (t - times[0]) / dt
    i = int(np.clip(np.floor(f), 0, len(times) - 2))
    w = float(np.clip(f - i, 0.0, 1.0))
    return ((1 - w) * xy[i] + w * xy[i + 1], (1 - w) * yaw[i] + w * yaw[i + 1],
            (1 - w) * speed[i] + w * speed[i + 1])
