"""The second camera pose of a pair, refined from the optical flow of the points that agree on one rigid motion.

The ego flow that a point's optical flow is compared with comes from the recorded poses and stamps. On real rigs
those are off by a few milliseconds (images stamped on arrival, jitter, rolling shutter) and centimetres (the
localisation): at 13 m/s a 5 ms stamp error moves a point 10 m beside the car by 3-4 px in a side camera, four
times the 0.83 px that tau2D is at 12 Hz, so static scenery reads as moving. The LiDAR gives every point's 3D
position in the first frame and the flow its pixel in the second: a RANSAC PnP from the recorded pose finds the
camera motion that most points (the static world) agree on, and the ego flow is taken from it. A correction larger
than a recording error can be (``max_shift_m``, ``max_turn_deg``), or one that too few points agree on, is not
used: then the recorded pose stands.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from selfsup_motion_ros.core.geometry import project_points
from selfsup_motion_ros.labels.ego_flow import CameraPair, EgoFlow, FlowField, ego_flow

_MIN_POINTS = 30


@dataclasses.dataclass(frozen=True)
class Refinement:
    """What ``refine_second_pose`` did: ``used`` (the refined pose replaced the recorded one), points tried and
    agreeing (inliers), and the correction's size: translation [m] and rotation [deg]."""

    used: bool
    points: int
    inliers: int
    shift_m: float
    turn_deg: float


def refine_second_pose(points: np.ndarray, pair: CameraPair, projection: EgoFlow, flow: FlowField | np.ndarray, *,
                       inlier_px: float, max_shift_m: float = 0.5, max_turn_deg: float = 2.0,
                       min_inlier_fraction: float = 0.3, max_points: int = 3000, occlusion_block: int = 0
                       ) -> tuple[CameraPair, EgoFlow, Refinement]:
    """The pair with ``T_cam1_ref`` refined and the points' ego flow from it (both as given when not used).

    Args:
        points: (N, 3+) points [m] in the pair's reference frame; projection: their ``ego_flow`` into ``pair``.
        flow: the pair's optical flow, a ``FlowField`` or an (H, W, 2) full-resolution array [px].
        inlier_px: a point agrees with a camera motion when it reprojects within this many pixels.
        max_shift_m / max_turn_deg: the largest correction of the recorded pose that is used.
        min_inlier_fraction: share of the tried points that must agree.
        max_points: at most this many visible points (evenly spaced) are tried.
        occlusion_block: as ``ego_flow``'s, for the recomputed projection.
    """
    visible = np.flatnonzero(projection.visible)
    if len(visible) < _MIN_POINTS:
        return pair, projection, Refinement(False, len(visible), 0, 0.0, 0.0)
    chosen = visible[np.linspace(0, len(visible) - 1, min(max_points, len(visible))).round().astype(np.int64)]
    observed = projection.uv0[chosen] + FlowField.of(flow).at(projection.uv0[chosen])  # pixels in image 1
    T1 = np.asarray(pair.T_cam1_ref, np.float64)
    if pair.readout_s > 0:
        # PnP fits one pose to the whole image: take each row's rolling-shutter shift at the recorded pose out of
        # the pixels, or the fit takes the rows' shear for camera motion and the ego flow then adds it again.
        global_shutter, _ = project_points(pair.calibration.K, T1, points[chosen])
        observed = observed - (projection.uv0[chosen] + projection.ego[chosen] - global_shutter)
    rvec, _ = cv2.Rodrigues(T1[:3, :3])
    tvec = T1[:3, 3].reshape(3, 1).copy()
    ok, rvec, tvec, inliers = cv2.solvePnPRansac(
        np.ascontiguousarray(points[chosen, :3], np.float64), np.ascontiguousarray(observed, np.float64),
        np.asarray(pair.calibration.K, np.float64), None, rvec, tvec, useExtrinsicGuess=True,
        iterationsCount=100, reprojectionError=float(inlier_px), confidence=0.999, flags=cv2.SOLVEPNP_ITERATIVE)
    agreeing = 0 if inliers is None else len(inliers)
    if not ok or agreeing < max(_MIN_POINTS, min_inlier_fraction * len(chosen)):
        return pair, projection, Refinement(False, len(chosen), agreeing, 0.0, 0.0)
    refined = np.eye(4)
    refined[:3, :3] = cv2.Rodrigues(rvec)[0]
    refined[:3, 3] = tvec.ravel()
    delta = refined @ np.linalg.inv(T1)  # the correction, in camera 1's frame
    shift = float(np.linalg.norm(delta[:3, 3]))
    turn = float(np.degrees(Rotation.from_matrix(delta[:3, :3]).magnitude()))
    if shift > max_shift_m or turn > max_turn_deg:
        return pair, projection, Refinement(False, len(chosen), agreeing, shift, turn)
    better = dataclasses.replace(pair, T_cam1_ref=refined)
    return better, ego_flow(points, better, occlusion_block=occlusion_block), \
        Refinement(True, len(chosen), agreeing, shift, turn)
