"""Pseudo static/dynamic mask per point (paper eq. 5): static iff |f2D| < tau2D and |f3D| < tau3D in every camera that
sees the point, thresholds defined per 0.5 s and scaled by the real image spacing; ground points are static. Each
BEV cluster of non-ground points then takes one state by a vote of its points (``object_vote``)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from selfsup_motion_ros.core.bev import GridConfig
from selfsup_motion_ros.core.geometry import project_points
from selfsup_motion_ros.labels.config import MaskConfig
from selfsup_motion_ros.labels.ego_flow import MIN_DEPTH_M, CameraPair, EgoFlow, FlowField, dynamic_flow, ego_flow
from selfsup_motion_ros.labels.lift import lift_flow, lift_jacobian, reliable_lift_norm

STATIC = 0
DYNAMIC = 1
IGNORE = -1
THRESHOLD_PERIOD_S = 0.5


@dataclass
class CameraEvidence:
    """What one camera says about the points of a sweep.

    Attributes:
        camera: camera name.
        projection: the points' ego flow into the pair.
        f2d: (N, 2) dynamic flow [px] (NaN where not visible).
        f3d: (N, 3) lifted scene flow [m] (NaN where not visible, +inf where unbounded).
        dynamic: (N,) bool, visible and over a threshold.
    """

    camera: str
    projection: EgoFlow
    f2d: np.ndarray
    f3d: np.ndarray
    dynamic: np.ndarray

    @property
    def visible(self) -> np.ndarray:
        """(N,) bool: the camera sees the point."""
        return self.projection.visible


def thresholds(dt_s: float, *, config: MaskConfig) -> tuple[float, float]:
    """(tau2D [px], tau3D [m]) for an image spacing ``dt_s`` [s], scaled from their 0.5 s definitions (tau2D no
    lower than ``config.min_tau_2d``)."""
    if not dt_s > 0:
        raise ValueError(f"image spacing must be > 0 s, got {dt_s}")
    scale = dt_s / THRESHOLD_PERIOD_S
    return max(config.tau_2d * scale, config.min_tau_2d), config.tau_3d * scale


def camera_evidence(points: np.ndarray, pair: CameraPair, flow: FlowField | np.ndarray, *,
                    config: MaskConfig) -> CameraEvidence:
    """Judge (N, 3+) points [m] of the pair's reference frame with one camera's optical flow (a ``FlowField`` or an
    (H, W, 2) full-resolution array [px])."""
    config = config.in_pixels_of(pair.reduction)
    projection = ego_flow(points, pair, occlusion_block=config.occlusion_block)
    return judge_points(points, pair, projection, dynamic_flow(flow, projection), config=config)


def judge_points(points: np.ndarray, pair: CameraPair, projection: EgoFlow, f2d: np.ndarray, *,
                 config: MaskConfig) -> CameraEvidence:
    """Lift the (N, 2) dynamic flow [px] of (N, 3+) points [m] and apply both thresholds (paper eq. 5)."""
    vis = projection.visible
    pts, flow_2d, uv0 = points[vis], f2d[vis], projection.uv0[vis]
    P = pair.projection0
    if pair.readout_s > 0:
        # a rolling-shutter row is posed at its own time; the lift uses the stamp's pose P, so it starts where P
        # puts the point, or it reads the rows' shift (the camera moving during the readout) as the point's motion
        uv0 = project_points(pair.calibration.K, pair.T_cam0_ref, pts, min_depth=MIN_DEPTH_M)[0]
    f3d = np.full((len(points), 3), np.nan)
    f3d[vis] = lift_flow(pts, P, uv0 + flow_2d)
    tau_2d, tau_3d = thresholds(pair.dt_s, config=config)
    if config.ego_flow_tolerance > 0:  # stamp and pose errors move a point's ego flow in proportion to it
        tau_2d = np.maximum(tau_2d, config.ego_flow_tolerance * np.linalg.norm(projection.ego[vis], axis=1))
    with np.errstate(invalid="ignore"):
        over_2d = np.linalg.norm(flow_2d, axis=1) >= tau_2d
        over_3d = np.linalg.norm(f3d[vis], axis=1) >= tau_3d
    if config.lift_flow_noise > 0:
        # where flow noise alone could exceed tau3D along some direction, judge only the reliable directions
        reliable, well_posed = reliable_lift_norm(lift_jacobian(pts, P, uv0), flow_2d,
                                                  flow_noise=config.lift_flow_noise, limit=tau_3d)
        over_3d = np.where(well_posed, over_3d, reliable >= tau_3d)
    dynamic = np.zeros(len(points), dtype=bool)
    dynamic[vis] = over_2d | over_3d
    return CameraEvidence(camera=pair.calibration.camera, projection=projection, f2d=f2d, f3d=f3d, dynamic=dynamic)


def combine_mask(points: np.ndarray, evidence: list[CameraEvidence], ground: np.ndarray, *, config: MaskConfig,
                 grid: GridConfig) -> np.ndarray:
    """(N,) int8 mask of (N, 3+) points: STATIC, DYNAMIC or IGNORE (no camera sees it and ``unseen`` is ignore,
    or the cameras disagree and ``disagreement`` is ignore).

    A point seen by several cameras is static only if all of them say so (static labels must be clean: they pin
    the predicted flow to zero). With ``config.object_vote`` each BEV cluster of non-ground points then takes one
    state by a vote of its labelled points (``object_vote``). ``ground`` is the (N,) bool ground estimate.
    """
    n = len(points)
    seen = np.zeros(n, dtype=bool)
    dynamic = np.zeros(n, dtype=bool)
    static = np.zeros(n, dtype=bool)
    for ev in evidence:
        if ev.visible.shape != (n,):
            raise ValueError(f"camera {ev.camera}: evidence for {ev.visible.shape} points, sweep has {n}")
        seen |= ev.visible
        dynamic |= ev.dynamic
        static |= ev.visible & ~ev.dynamic
    unseen = {"ignore": IGNORE, "dynamic": DYNAMIC, "static": STATIC}[config.unseen]
    mask = np.where(seen, np.where(dynamic, DYNAMIC, STATIC), unseen).astype(np.int8)
    if config.disagreement == "ignore":
        mask[dynamic & static] = IGNORE
    if config.object_vote > 0:
        judged = [(ev.visible, ev.dynamic) for ev in evidence] if config.object_conflict == "ignore" else ()
        mask = object_vote(points, mask, ~ground, share=config.object_vote, cell=config.object_cell,
                           cameras=judged)
    if config.cone_ratio > 0:
        # base_link: x forward, y left (the code's |y| > 4|x| was in nuScenes' LiDAR frame, where y is forward)
        mask[np.abs(points[:, 0]) > config.cone_ratio * np.abs(points[:, 1])] = DYNAMIC
    if config.pillar_vote:
        mask = _pillar_vote(points, mask, fraction=config.pillar_static_fraction, grid=grid)
    if config.ground_static:
        mask[ground] = STATIC
    return mask


MIN_OBJECT_VOTERS = 3  # labelled points a cluster needs before its vote overrules them
MIN_CAMERA_VOTERS = 10  # points of a cluster one camera must judge before its verdict on the cluster counts


def object_vote(points: np.ndarray, mask: np.ndarray, movable: np.ndarray, *, share: float, cell: float,
                cameras: Sequence[tuple[np.ndarray, np.ndarray]] = ()) -> np.ndarray:
    """(N,) int8 mask where every BEV cluster of the ``movable`` points takes one state.

    Clusters are the 8-connected components of the ``cell`` [m] BEV cells that hold movable (non-ground) points of
    the (N, 2+) ``points`` [m]. A cluster with at least ``MIN_OBJECT_VOTERS`` labelled (not IGNORE) points is
    DYNAMIC, all of it (its unlabelled points too), when at least ``share`` of them are, else STATIC; the others
    and the points not movable keep ``mask``.

    ``cameras``: each camera's (N,) bool judged points and (N,) bool dynamic verdicts. A cluster that one camera
    calls dynamic (at least ``share`` of the points it judged there) and another static (under 1 - ``share``; the
    larger of the two shares is both sides' bar), each over at least ``MIN_CAMERA_VOTERS`` points, is IGNORE, all
    of it: an object moves or stands for every
    camera at once, so one of them is wrong about all of it (close vehicles at the largest ego flows, whose
    uniform panels the flow fails on), and which one is not known.
    """
    if not 0 < share <= 1:
        raise ValueError(f"object vote share must be in (0, 1], got {share}")
    if not cell > 0:
        raise ValueError(f"object vote cell must be > 0 m, got {cell}")
    if mask.shape != (len(points),) or movable.shape != (len(points),):
        raise ValueError(f"mask {mask.shape} and movable {movable.shape} must both be ({len(points)},)")
    for judged, says_dynamic in cameras:
        if judged.shape != (len(points),) or says_dynamic.shape != (len(points),):
            raise ValueError(f"camera verdicts {judged.shape} / {says_dynamic.shape} must both be ({len(points)},)")
    out = mask.copy()
    idx = np.flatnonzero(movable)
    if len(idx) == 0:
        return out
    ij = np.floor(np.asarray(points[idx, :2], dtype=np.float64) / cell).astype(np.int64)
    ij -= ij.min(axis=0)
    occupied = np.zeros(tuple(ij.max(axis=0) + 1), dtype=bool)
    occupied[ij[:, 0], ij[:, 1]] = True
    components, count = ndimage.label(occupied, structure=np.ones((3, 3), dtype=bool))
    cluster = components[ij[:, 0], ij[:, 1]]
    labelled = mask[idx] != IGNORE
    voters = np.bincount(cluster[labelled], minlength=count + 1)
    dynamic = np.bincount(cluster[labelled & (mask[idx] == DYNAMIC)], minlength=count + 1)
    votes = voters[cluster] >= MIN_OBJECT_VOTERS
    out[idx[votes]] = np.where(dynamic[cluster[votes]] >= share * voters[cluster[votes]], DYNAMIC, STATIC)
    calls_dynamic = np.zeros(count + 1, dtype=bool)
    calls_static = np.zeros(count + 1, dtype=bool)
    decisive = max(share, 1.0 - share)  # so that no camera calls one cluster both (a share under 0.5)
    for judged, says_dynamic in cameras:
        seen = judged[idx]
        n_judged = np.bincount(cluster[seen], minlength=count + 1)
        n_dynamic = np.bincount(cluster[seen & says_dynamic[idx]], minlength=count + 1)
        enough = n_judged >= MIN_CAMERA_VOTERS
        calls_dynamic |= enough & (n_dynamic >= decisive * n_judged)
        calls_static |= enough & (n_dynamic < (1.0 - decisive) * n_judged)
    conflict = calls_dynamic & calls_static
    conflict[0] = False  # component 0 is the empty background of the label image
    out[idx[conflict[cluster]]] = IGNORE
    return out


def _pillar_vote(points: np.ndarray, mask: np.ndarray, *, fraction: float, grid: GridConfig) -> np.ndarray:
    """Every point of a pillar with labelled points takes the pillar's state: static if > ``fraction`` are."""
    cell = grid.linear_cell_of(points)
    labelled = (mask != IGNORE) & (cell >= 0)
    size = grid.width * grid.height
    n_labelled = np.bincount(cell[labelled], minlength=size)
    n_static = np.bincount(cell[labelled & (mask == STATIC)], minlength=size)
    out = mask.copy()
    inside = cell >= 0
    has = np.zeros(len(mask), dtype=bool)
    has[inside] = n_labelled[cell[inside]] > 0
    static_pillar = np.zeros(len(mask), dtype=bool)
    static_pillar[has] = n_static[cell[has]] > fraction * n_labelled[cell[has]]
    out[has] = np.where(static_pillar[has], STATIC, DYNAMIC)
    return out
