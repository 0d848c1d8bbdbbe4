"""Labelling one sweep: flow per camera, ego flow, lift and thresholds, ground, mask, SLIC and piece fusion."""

from __future__ import annotations

import time
from collections import defaultdict
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np

from selfsup_motion_ros.core.bev import GridConfig
from selfsup_motion_ros.labels.config import LabelsConfig
from selfsup_motion_ros.labels.ego_flow import (CameraPair, dense_ego_flow, dynamic_flow, ego_flow,
                                                silhouette_points)
from selfsup_motion_ros.labels.ego_refine import refine_second_pose
from selfsup_motion_ros.labels.frame_interval import fit_frame_interval
from selfsup_motion_ros.labels.flow import FlowBackend, make_flow_backend
from selfsup_motion_ros.labels.ground import classify_ground
from selfsup_motion_ros.labels.mask import CameraEvidence, combine_mask, judge_points
from selfsup_motion_ros.labels.pieces import CameraSegments, fuse_pieces, segment_flow

STAGES = ("flow", "ego_flow", "lift_mask", "slic", "piece_fusion")


@dataclass
class CameraDebug:
    """One camera's intermediate results, kept for pictures: the pair, its (H, W, 2) flow, evidence, segments."""

    pair: CameraPair
    flow: np.ndarray
    evidence: CameraEvidence
    segments: CameraSegments


@dataclass
class SweepLabels:
    """Labels of one sweep's points (N of them, in the sweep's ego frame).

    Attributes:
        mask: (N,) int8 static (0) / dynamic (1) / ignore (-1).
        pieces: (N,) int32 rigid piece ids, -1 = none.
        ground: (N,) bool ground estimate.
        seen: (N,) bool, some camera sees the point.
        cameras: the cameras that contributed.
        debug: per-camera intermediates when asked for (pictures), else empty.
    """

    mask: np.ndarray
    pieces: np.ndarray
    ground: np.ndarray
    seen: np.ndarray
    cameras: list[str]
    debug: list[CameraDebug] = field(default_factory=list)


class StageTimer:
    """Wall time per labelling stage [s], summed over calls."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)

    @contextmanager
    def stage(self, name: str):
        start = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[name] += time.perf_counter() - start


class SweepLabeler:
    """Labels sweeps with one flow backend (built once: DIS and RAFT keep state between calls)."""

    def __init__(self, config: LabelsConfig, grid: GridConfig, *, flow: FlowBackend | None = None) -> None:
        self.config = config
        self.grid = grid
        self.flow = flow if flow is not None else make_flow_backend(config.flow)
        self.timer = StageTimer()

    def label(self, points: np.ndarray, cameras: list[CameraPair], *, lidar_origin: np.ndarray,
              keep_debug: bool = False) -> SweepLabels:
        """Label (N, 4) float32 points [m] of one sweep, in its ego frame (z up), with each camera's image pair.

        Args:
            points: the sweep's points; ``cameras`` map this frame into their images.
            lidar_origin: (3,) LiDAR position in the same frame [m] (occlusion test of the pieces).
            keep_debug: keep per-camera flow, evidence and segments in ``SweepLabels.debug``.
        """
        if points.ndim != 2 or points.shape[1] < 3:
            raise ValueError(f"points must be (N, >=3), got shape {points.shape}")
        timer = self.timer
        evidence, segments, debug = [], [], []
        with timer.stage("lift_mask"):
            ground, low = classify_ground(points, config=self.config.ground)
        for pair in cameras:
            # pixel settings in the camera's own pixels, whatever its images were shrunk to
            mask_config = self.config.mask.in_pixels_of(pair.reduction)
            with timer.stage("ego_flow"):
                projection = ego_flow(points, pair, occlusion_block=mask_config.occlusion_block)
                width, height = pair.calibration.width, pair.calibration.height
                seed = (dense_ego_flow(projection, width, height, size=self.flow.working_size(width, height))
                        if self.config.flow.ego_prior else None)
            with timer.stage("flow"):
                flow = self.flow.field(pair.image0, pair.image1, initial=seed)
            with timer.stage("ego_flow"):
                if mask_config.refine_ego_motion:
                    pair, projection, _ = refine_second_pose(points, pair, projection, flow,
                                                             inlier_px=mask_config.refine_inlier_px,
                                                             max_shift_m=mask_config.refine_max_shift,
                                                             max_turn_deg=mask_config.refine_max_turn,
                                                             occlusion_block=mask_config.occlusion_block)
                if mask_config.fit_frame_interval:
                    projection, _ = fit_frame_interval(points, pair, projection, flow,
                                                       static=ground,
                                                       max_error_s=mask_config.max_interval_error)
                judged = projection  # the points this camera gives evidence on
                if mask_config.silhouette_block:
                    judged = projection.without(silhouette_points(projection.uv0, projection.depth0,
                                                                  projection.visible,
                                                                  block=mask_config.silhouette_block))
                f2d = dynamic_flow(flow, judged)
            with timer.stage("lift_mask"):
                ev = judge_points(points, pair, judged, f2d, config=mask_config)
            with timer.stage("slic"):
                seg = CameraSegments(segments=segment_flow(flow, config=self.config.pieces), uv=projection.uv0,
                                     visible=projection.visible,
                                     image_size=(pair.calibration.width, pair.calibration.height))
            evidence.append(ev)
            segments.append(seg)
            if keep_debug:
                debug.append(CameraDebug(pair=pair, flow=flow.full(), evidence=ev, segments=seg))
        with timer.stage("lift_mask"):
            mask = combine_mask(points, evidence, ground, config=self.config.mask, grid=self.grid)
        with timer.stage("piece_fusion"):
            pieces = fuse_pieces(points, mask, low, segments, lidar_origin=lidar_origin,
                                 config=self.config.pieces, grid=self.grid)
        seen = np.zeros(len(points), dtype=bool)
        for ev in evidence:
            seen |= ev.visible
        return SweepLabels(mask=mask, pieces=pieces, ground=ground, seen=seen,
                           cameras=[p.calibration.camera for p in cameras], debug=debug)
