"""The time between a pair's two exposures, fitted to the optical flow of the static world.

Static scenery flows by the ego motion over the interval between the two exposures, so an interval error shows as
a residual along each point's ego-flow velocity (the rate at which its pixel in the second image moves with that
image's time): an image stamped 5 ms late at 12 Hz makes every static point flow 6 % farther than its recorded ego
flow, 3-4 px beside a car at 13 m/s against the 0.83 px of tau2D. One number per pair, the second exposure's time
error, is fitted robustly to the visible ground points (static by the method's own rule; fitted to every point, the
fit took up the motion of traffic and cost a tenth of the moving recall on a busy scene). One number cannot bend
the ego motion's direction as a full pose refit (``labels.ego_refine``) can.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from selfsup_motion_ros.core.geometry import project_points
from selfsup_motion_ros.labels.ego_flow import MIN_DEPTH_M, CameraPair, EgoFlow, FlowField

_MIN_POINTS = 30
_RATE_STEP_S = 1e-3  # finite-difference step of the pixel velocity; the pose is linear in time over it
_TRIM_ITERATIONS = 4


@dataclasses.dataclass(frozen=True)
class IntervalFit:
    """What ``fit_frame_interval`` did: ``error_s`` the fitted time error of the second exposure [s] (0 when not
    used), ``points`` tried, ``used``."""

    used: bool
    points: int
    error_s: float


def pixel_velocity(points: np.ndarray, pair: CameraPair) -> np.ndarray:
    """(N, 2) rate [px/s] at which the pixels of (N, 3+) points [m] in the second image move with that image's
    time (NaN behind the camera); needs ``pair.T_cam1_rate``."""
    if pair.T_cam1_rate is None:
        raise ValueError(f"camera {pair.calibration.camera}: the pair has no T_cam1_rate to fit its interval with")
    T1 = np.asarray(pair.T_cam1_ref)
    K = pair.calibration.K
    now, _ = project_points(K, T1, points, min_depth=MIN_DEPTH_M)
    later, _ = project_points(K, T1 + _RATE_STEP_S * np.asarray(pair.T_cam1_rate), points, min_depth=MIN_DEPTH_M)
    return (later - now) / _RATE_STEP_S


def fit_frame_interval(points: np.ndarray, pair: CameraPair, projection: EgoFlow, flow: FlowField | np.ndarray, *,
                       static: np.ndarray, max_error_s: float, keep: float = 0.7, prior_s: float = 0.01,
                       flow_noise_px: float = 1.0, max_points: int = 5000) -> tuple[EgoFlow, IntervalFit]:
    """The points' ego flow with the second exposure's time error fitted to the flow, and what was fitted.

    Least squares of the residual (flow - ego flow) on the pixel velocity over the ``keep`` share of the
    ``static`` points that fit best (trimmed, from the recorded stamps: a misjudged ground point is left out), with
    a zero-mean prior of ``prior_s`` [s] against ``flow_noise_px`` of flow error (in the camera's own pixels, of
    which the pair's images may hold fewer: ``CameraPair.reduction``), so that a standing ego (no pixel velocity)
    keeps its stamps.

    Args:
        points: (N, 3+) points [m] in the pair's reference frame; projection: their ``ego_flow`` into ``pair``.
        flow: the pair's optical flow, a ``FlowField`` or an (H, W, 2) full-resolution array [px].
        static: (N,) bool, the points known to be static (the ground estimate).
        max_error_s: a fit larger than this [s] is not used (the recorded stamps stand).
        max_points: at most this many static points (evenly spaced) are fitted.
    """
    if not 0 < keep <= 1:
        raise ValueError(f"keep must be in (0, 1], got {keep}")
    if static.shape != (len(points),):
        raise ValueError(f"static must be ({len(points)},) bool, got shape {static.shape}")
    usable = np.flatnonzero(projection.visible & static)
    if pair.T_cam1_rate is None or len(usable) < _MIN_POINTS:
        return projection, IntervalFit(False, len(usable), 0.0)
    chosen = usable[np.linspace(0, len(usable) - 1, min(max_points, len(usable))).round().astype(np.int64)]
    rate = pixel_velocity(points[chosen], pair)
    residual = (FlowField.of(flow).at(projection.uv0[chosen]) - projection.ego[chosen]).astype(np.float64)
    ok = np.isfinite(rate).all(axis=1) & np.isfinite(residual).all(axis=1)
    rate, residual = rate[ok], residual[ok]
    if len(rate) < _MIN_POINTS:
        return projection, IntervalFit(False, len(rate), 0.0)
    damping = (flow_noise_px / pair.reduction / prior_s) ** 2
    n_keep = max(_MIN_POINTS, int(keep * len(rate)))
    error = 0.0
    for _ in range(_TRIM_ITERATIONS):
        misfit = np.linalg.norm(residual - error * rate, axis=1)
        best = np.argpartition(misfit, n_keep - 1)[:n_keep]
        error = float(np.sum(rate[best] * residual[best]) / (np.sum(rate[best] ** 2) + damping))
    if not abs(error) <= max_error_s:
        return projection, IntervalFit(False, len(rate), error)
    visible = np.flatnonzero(projection.visible)
    ego = projection.ego.copy()
    ego[visible] += error * pixel_velocity(points[visible], pair)
    return dataclasses.replace(projection, ego=ego), IntervalFit(True, len(rate), error)
