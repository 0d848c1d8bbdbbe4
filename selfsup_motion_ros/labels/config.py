"""Configuration of pseudo-label generation (YAML section ``labels``).

Thresholds follow the paper and its code (docs: /work/shared/reference/method-facts.md); where the paper and the code
disagree the paper is the default and the code's behaviour an option.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Literal

from selfsup_motion_ros.core.checks import require
from selfsup_motion_ros.core.reduction import REDUCTIONS, reduced_size


def working_scale(width: int, *, scale: float, max_width: int = 0) -> float:
    """The fraction of an image ``width`` [px] wide that a stage works at: ``scale``, and at most ``max_width`` px
    wide when that is set (> 0), so that a stage's cost does not grow with the camera's resolution."""
    return min(scale, max_width / width) if max_width > 0 else scale


def working_size(width: int, height: int, *, scale: float, max_width: int = 0) -> tuple[int, int]:
    """(w, h) [px] a stage works at for an image of width x height px (``working_scale``; at least 8 px a side)."""
    fraction = working_scale(width, scale=scale, max_width=max_width)
    return max(8, round(width * fraction)), max(8, round(height * fraction))


@dataclass(frozen=True)
class FlowConfig:
    """Optical flow backend.

    Attributes:
        backend: ``dis`` (OpenCV DIS, CPU, default) or ``raft`` (torchvision RAFT, weights from ``raft_weights``).
        dis_preset: DIS preset ``ultrafast`` / ``fast`` / ``medium``.
        scale: working resolution as a fraction of the image size; the flow stays there (``labels.ego_flow.FlowField``).
        max_width: the working resolution is at most this wide [px] (0 = ``scale`` alone), so that the flow's cost
            does not grow with the camera's resolution.
        max_sweep_pixels: the flows of one sweep's cameras together work on at most this many pixels: where they
            would take more, every image of the sweep is shrunk by 2, 4 or 8 before anything else (a JPEG during
            its decoding, ``core.reduction``), so that a rig's cameras are labelled in time whatever their number
            and resolution (0 = never shrunk). The default, six 480 x 270 flows, leaves nuScenes-like rigs of up to
            800 x 450 px and three 1280 x 720 cameras as they are and halves six 1920 x 1080 or 1600 x 900 ones
            (docs/benchmarks.md).
        raft_model: ``raft_small`` or ``raft_large``.
        raft_weights: path of a local state-dict file (e.g. torchvision's ``raft_large_C_T_SKHT_K_V2`` saved with
            ``torch.save(model.state_dict(), path)``); never downloaded at run time.
        raft_iters: RAFT refinement iterations.
        device: torch device for RAFT (``cpu``, ``cuda``).
        ego_prior: seed DIS with the points' ego flow, densified: fast ego motion gives side cameras flows of 100+ px
            that DIS alone misses (RAFT ignores the seed).
        ego_warp: DIS measures the residual against the second image warped back by the ego flow instead of
            refining it as a seed (``labels.flow.DisFlow``): a seed reaches only DIS's coarsest scale, and close,
            weakly textured static surfaces (parked cars, walls) came out short of their ego flow, so moving.
    """

    backend: Literal["dis", "raft"] = "dis"
    dis_preset: Literal["ultrafast", "fast", "medium"] = "medium"
    scale: float = 0.5
    max_width: int = 0
    max_sweep_pixels: int = 800_000
    raft_model: Literal["raft_small", "raft_large"] = "raft_large"
    raft_weights: str = ""
    raft_iters: int = 12
    device: str = "cpu"
    ego_prior: bool = True
    ego_warp: bool = True

    def __post_init__(self) -> None:
        require("labels.flow.", "> 0", scale=self.scale, raft_iters=self.raft_iters)
        if self.max_width < 0:
            raise ValueError(f"labels.flow.max_width must be >= 0 px (0 = scale alone), got {self.max_width}")
        if self.max_sweep_pixels < 0:
            raise ValueError(f"labels.flow.max_sweep_pixels must be >= 0 (0 = never shrunk), got "
                             f"{self.max_sweep_pixels}")
        if self.scale > 1:
            raise ValueError(f"labels.flow.scale must be in (0, 1], got {self.scale}")

    def working_size(self, width: int, height: int) -> tuple[int, int]:
        """The flow's working (w, h) [px] for an image of width x height px."""
        return working_size(width, height, scale=self.scale, max_width=self.max_width)

    def sweep_reduction(self, sizes: list[tuple[int, int]]) -> int:
        """The smallest of ``core.reduction.REDUCTIONS`` that brings the flows of a sweep's cameras, images of
        (width, height) ``sizes`` [px], within ``max_sweep_pixels`` (the largest where none does)."""
        if self.max_sweep_pixels == 0:
            return 1
        for reduction in REDUCTIONS:
            w_h = [self.working_size(*reduced_size(width, height, reduction)) for width, height in sizes]
            if sum(w * h for w, h in w_h) <= self.max_sweep_pixels:
                return reduction
        return REDUCTIONS[-1]


@dataclass(frozen=True)
class GroundConfig:
    """Ground estimate by height that follows slopes: per coarse BEV cell, a low percentile of the point heights.

    Attributes:
        cell_size: coarse cell edge [m].
        percentile: height percentile taken as the cell's ground height.
        max_height: points up to this far above their cell's ground height are ground [m].
        max_step: a cell whose ground is this much above the median of its neighbours (e.g. a cell filled by a car's
            body) takes the neighbours' median instead [m].
        min_points: cells with fewer points take their neighbours' median.
        object_height, object_cell: a ground-band point whose ``object_cell`` [m] BEV cell also holds a point
            more than ``object_height`` [m] above the ground is the base of an object, not ground; 0 = off.
    """

    cell_size: float = 2.0
    percentile: float = 5.0
    max_height: float = 0.15
    max_step: float = 0.25
    min_points: int = 3
    object_height: float = 0.5
    object_cell: float = 0.25

    def __post_init__(self) -> None:
        require("labels.ground.", "> 0", cell_size=self.cell_size, max_height=self.max_height, max_step=self.max_step,
                  object_cell=self.object_cell)
        if not 0 <= self.percentile <= 100:
            raise ValueError(f"labels.ground.percentile must be in [0, 100], got {self.percentile}")


@dataclass(frozen=True)
class MaskConfig:
    """Static/dynamic mask (paper eq. 5).

    Attributes:
        tau_2d: dynamic optical flow threshold per 0.5 s [px]; scaled by dt / 0.5 of the real image spacing.
        tau_3d: lifted scene flow threshold per 0.5 s [m]; scaled the same way.
        unseen: state of points no camera sees: ``ignore`` (default, excluded from both losses: there is no evidence
            either way, and calling them dynamic feeds static background to the Chamfer loss while calling them static
            pins possibly moving objects to zero), ``dynamic`` (the original code) or ``static``.
        disagreement: state of a point that some of the cameras seeing it call dynamic and others static:
            ``ignore`` (default: conflicting evidence is no label; on a clean simulated scene such points are
            seven parts static background to one part moving) or ``dynamic`` (any camera decides, the original
            code).
        lift_flow_noise: expected optical flow error [px]. Near the camera's height a point's plane images to a
            line and the lift blows up along the viewing direction; where this error alone could move the lifted
            point by tau3D or more, the 3D test uses only the directions it cannot (truncated SVD of the lift's
            Jacobian), so a far object's sideways motion still counts. 0 = exact lift everywhere (paper).
        cone_ratio: original-code option, > 0 forces the cone along the driving axis dynamic: |x| > cone_ratio * |y|
            in base_link (the code's |y| > 4 |x| in nuScenes' LiDAR frame, whose y points forward); 0 = off.
        pillar_vote: original-code option: a pillar (BEV cell of the grid) is static if more than
            ``pillar_static_fraction`` of its labelled points are, and all its points take the pillar's state.
        pillar_static_fraction: see ``pillar_vote``.
        ground_static: ground points are static (paper).
        occlusion_block: a point deeper than the nearest point of its block of this many pixels (by 5 % + 0.3 m)
            is hidden from that camera: the LiDAR on the roof sees surfaces the camera does not, whose pixels show
            the occluder's flow. 0 = off (paper).
        silhouette_block: a point whose 3 x 3 blocks of this many pixels hold points 30 % + 0.5 m apart in depth
            is on a silhouette, where the flow of the near and far surfaces bleed into each other: not evidence
            from that camera. 0 = off (paper).
        min_tau_2d: floor of the scaled tau2D [px] for flow backends noisier than the 0.83 px that tau2D becomes at
            12 Hz; 0 = the paper's threshold.
        refine_ego_motion: refine each pair's second camera pose from the flow of the points most agree on
            (``labels.ego_refine``) before the ego flow is subtracted: stamp offsets, jitter, rolling shutter and
            pose noise of real rigs otherwise read as motion. refine_inlier_px: a point agrees within this [px]
            (DIS flow errors of 1-5 px: at 1.5 px only a third of the static points of a clean scene agree).
            refine_max_shift / refine_max_turn: the largest correction of the recorded pose that is used [m] /
            [deg], how far off the rig's stamps, poses and calibration can be; a larger one is taken for a fit to
            something moving and the recorded pose stands (docs/method.md: 0.5 deg / 0.25 m trade precision on
            one realism scene for recall on another).
        fit_frame_interval: fit each pair's second exposure time to the flow of the static world before the ego
            flow is subtracted (``labels.frame_interval``): images stamped on arrival carry milliseconds of jitter,
            and at 12 Hz 5 ms is 6 % of every static point's ego flow. max_interval_error: a larger fit is not
            used, the stamps stand [s].
        ego_flow_tolerance: a point's 2D residual must also exceed this fraction of its own ego flow to count as
            motion: flow errors (DIS underestimates large flows) and what is left of stamp and pose errors grow
            with the ego flow, which at 12 Hz reaches 60 px beside a car at 13 m/s. 0 = the paper's fixed tau2D.
            Dimensionless, so it holds at any resolution, focal length and frame rate.
        object_vote: objects move as one: the non-ground points of one BEV cluster (8-connected cells of
            ``object_cell`` [m] that hold non-ground points) are all dynamic when at least this share of its
            labelled points are, else all static (a cluster with fewer than 3 labelled points keeps its labels).
            A point's flow error is its own, an object's motion is shared: on four validation scenes the vote
            raised dynamic precision by 0.02-0.13 with moving recall within 0.01, and an all-static scene's
            share labelled dynamic fell from 1.08 % to 0.24 % (docs/method.md). 0 = off (the paper: every point
            by itself).
        object_conflict: what a cluster becomes when one camera calls it dynamic and another static (each by the
            vote's share of the points it judged there): ``ignore`` (no label: one camera is wrong about the whole
            object, and which is not known) or ``vote`` (the vote of its points decides). On the realism preset
            it raised dynamic precision by 0.004-0.118 on four scenes at the same or a higher moving recall, with
            0-5 % more of the moving points unlabelled; on clean scenes the same precision and recall
            (docs/method.md).
    """

    tau_2d: float = 5.0
    tau_3d: float = 1.0
    unseen: Literal["ignore", "dynamic", "static"] = "ignore"
    disagreement: Literal["ignore", "dynamic"] = "ignore"
    lift_flow_noise: float = 0.5
    cone_ratio: float = 0.0
    pillar_vote: bool = False
    pillar_static_fraction: float = 0.6
    ground_static: bool = True
    occlusion_block: int = 16
    silhouette_block: int = 8
    min_tau_2d: float = 0.0
    refine_ego_motion: bool = False
    refine_inlier_px: float = 4.0
    refine_max_shift: float = 0.5
    refine_max_turn: float = 2.0
    fit_frame_interval: bool = True
    max_interval_error: float = 0.03
    ego_flow_tolerance: float = 0.05
    object_vote: float = 0.7
    object_cell: float = 0.25
    object_conflict: Literal["vote", "ignore"] = "ignore"

    def __post_init__(self) -> None:
        require("labels.mask.", "> 0", tau_2d=self.tau_2d, tau_3d=self.tau_3d, refine_inlier_px=self.refine_inlier_px,
                refine_max_shift=self.refine_max_shift, refine_max_turn=self.refine_max_turn,
                max_interval_error=self.max_interval_error, object_cell=self.object_cell)
        if not 0 <= self.object_vote <= 1:
            raise ValueError(f"labels.mask.object_vote must be a share in [0, 1] (0 = off), got {self.object_vote}")
        if not 0 <= self.ego_flow_tolerance < 1:
            raise ValueError(f"labels.mask.ego_flow_tolerance must be in [0, 1), got {self.ego_flow_tolerance}")
        if self.occlusion_block < 0 or self.silhouette_block < 0 or self.min_tau_2d < 0:
            raise ValueError(f"labels.mask.occlusion_block, silhouette_block and min_tau_2d must be >= 0, got "
                             f"{self.occlusion_block}, {self.silhouette_block}, {self.min_tau_2d}")
        if self.cone_ratio < 0 or self.lift_flow_noise < 0:
            raise ValueError(f"labels.mask.cone_ratio and lift_flow_noise must be >= 0, got "
                             f"{self.cone_ratio}, {self.lift_flow_noise}")
        if not 0 <= self.pillar_static_fraction <= 1:
            raise ValueError(f"labels.mask.pillar_static_fraction must be in [0, 1], got {self.pillar_static_fraction}")

    def in_pixels_of(self, reduction: int) -> MaskConfig:
        """The settings for the camera's images shrunk by ``reduction`` (``core.reduction``): every pixel setting
        is in the camera's own pixels, so that shrinking its images for time does not change its labels."""
        if reduction == 1:
            return self

        def block(px: int) -> int:
            return max(1, round(px / reduction)) if px > 0 else 0

        return dataclasses.replace(self, tau_2d=self.tau_2d / reduction, min_tau_2d=self.min_tau_2d / reduction,
                                   lift_flow_noise=self.lift_flow_noise / reduction,
                                   refine_inlier_px=self.refine_inlier_px / reduction,
                                   occlusion_block=block(self.occlusion_block),
                                   silhouette_block=block(self.silhouette_block))


@dataclass(frozen=True)
class PiecesConfig:
    """Rigid pieces from SLIC over-segmentation of the flow images.

    Attributes:
        n_segments: SLIC segments per image (the original's 80 px regions at 1600x900 give ~225).
        scale: SLIC working resolution as a fraction of the image size.
        max_width: SLIC works at most this wide [px] (0 = ``scale`` alone).
        compactness: SLIC compactness on the colour-coded flow (Lab space).
        max_iter: SLIC iterations.
        occlusion_margin: within a piece, points farther than d_min + this (BEV range from the LiDAR) are dropped [m].
        camera_overlap: pieces of different cameras sharing more than this fraction of the smaller piece merge.
        min_points: pieces with this many points or fewer are dropped.
        max_static_fraction: pieces whose static fraction exceeds this are dropped.
    """

    n_segments: int = 225
    scale: float = 0.25
    max_width: int = 0
    compactness: float = 10.0
    max_iter: int = 5
    occlusion_margin: float = 2.0
    camera_overlap: float = 0.1
    min_points: int = 4
    max_static_fraction: float = 0.15

    def __post_init__(self) -> None:
        require("labels.pieces.", "> 0", n_segments=self.n_segments, scale=self.scale, compactness=self.compactness,
                  max_iter=self.max_iter)
        if self.scale > 1:
            raise ValueError(f"labels.pieces.scale must be in (0, 1], got {self.scale}")
        if self.max_width < 0:
            raise ValueError(f"labels.pieces.max_width must be >= 0 px (0 = scale alone), got {self.max_width}")

    def working_size(self, width: int, height: int) -> tuple[int, int]:
        """SLIC's working (w, h) [px] for an image of width x height px."""
        return working_size(width, height, scale=self.scale, max_width=self.max_width)


@dataclass(frozen=True)
class WindowConfig:
    """Which sweeps make a labelled window, as offsets from the current sweep in seconds.

    Attributes:
        frame_offsets: loss frames; the first must be 0 (the current frame), then the predicted set.
        input_offsets: the model's input keyframes (past pillar sweeps), oldest first.
        stride: time between the current sweeps of successive windows [s].
        sweep_tolerance: a frame takes the sweep nearest to its time if within this [s].
        camera_tolerance: a sweep's image is the camera frame nearest to it if within this [s].
        camera_timeout: a camera with no usable frame pair this long after a sweep is left out of its labels [s].
        ego_x_range, ego_y_range: the ego-vehicle box in base_link (x forward, y left) [m]: the sweeps' points on
            it are removed before labelling. The paper's box is [-0.8, 0.8] x [-1.5, 2.5] m about nuScenes' LiDAR
            (x right, y forward, 0.94 m ahead of base_link); the default is that box in base_link, grown to cover
            the simulator's ego body (4.08 x 1.73 m, 1.34 m ahead of the rear axle).
        label_margin: a sweep's points within the grid crop grown by this are labelled and stored; later frames of
            a window are shifted by the ego motion, so points outside the crop in their own frame may fall inside [m].
        target_margin: the loss frames other than the current one keep their points this far outside the grid crop
            (x and y) [m]: an object near the grid's edge moving out of it is still found in the later frames by the
            cluster registration (a car at 15 m/s leaves 15 m in the 1 s frame); at most ``label_margin``.
        max_backlog: at most this many windows wait for labelling; older ones are skipped (counted) when it grows.
        max_sweeps: hard bound on buffered sweeps; max_frames_per_camera likewise for images.
        max_camera_lead: a camera frame stamped more than this ahead of the newest sweep is rejected (counted): a
            camera clock in the future must not move the builder's time past every window it is waiting for [s].
        camera_delay: how long after its exposure the rig stamps an image (a camera driver's latency) [s]: images
            are paired with sweeps, and posed, at their stamp minus this. 5 ms of error moves a point 10 m beside
            a car at 13 m/s by 3-4 px in a side camera, which the 2D test reads as motion.
        rolling_shutter: the cameras' rolling-shutter readout, the first row's exposure to the last one's [s]
            (0: a global shutter); an image's stamp less ``camera_delay`` is its middle row's exposure. Each point
            is posed at its row's time: beside a car at 13 m/s, 15 ms between a row and the middle one is 6 % of a
            close point's ego flow.
    """

    frame_offsets: tuple[float, ...] = (0.0, -0.5, 0.5, 1.0)
    input_offsets: tuple[float, ...] = (-1.0, -0.5, 0.0)
    stride: float = 0.5
    sweep_tolerance: float = 0.03
    camera_tolerance: float = 0.06
    camera_timeout: float = 0.5
    ego_x_range: tuple[float, float] = (-0.76, 3.45)
    ego_y_range: tuple[float, float] = (-0.9, 0.9)
    label_margin: float = 16.0
    target_margin: float = 16.0
    max_backlog: int = 4
    max_sweeps: int = 200
    max_frames_per_camera: int = 40
    max_camera_lead: float = 2.0
    camera_delay: float = 0.0
    rolling_shutter: float = 0.0

    def __post_init__(self) -> None:
        if not self.frame_offsets or self.frame_offsets[0] != 0.0:
            raise ValueError(f"labels.window.frame_offsets must start with 0.0, got {self.frame_offsets}")
        if len(set(self.frame_offsets)) != len(self.frame_offsets):
            raise ValueError(f"labels.window.frame_offsets has duplicates: {self.frame_offsets}")
        if not self.input_offsets:
            raise ValueError("labels.window.input_offsets must not be empty")
        require("labels.window.", "> 0", stride=self.stride, sweep_tolerance=self.sweep_tolerance,
                  camera_tolerance=self.camera_tolerance, camera_timeout=self.camera_timeout,
                  max_backlog=self.max_backlog, max_sweeps=self.max_sweeps,
                  max_frames_per_camera=self.max_frames_per_camera, max_camera_lead=self.max_camera_lead)
        if not 0 <= self.target_margin <= self.label_margin:
            raise ValueError(f"labels.window.target_margin must be in [0, label_margin = {self.label_margin}] m, got "
                             f"{self.target_margin}")
        if not 0 <= self.rolling_shutter < 0.1:
            raise ValueError(f"labels.window.rolling_shutter must be a readout in [0, 0.1) s, got "
                             f"{self.rolling_shutter}")
        if not abs(self.camera_delay) < self.camera_tolerance + 1.0:
            raise ValueError(f"labels.window.camera_delay must be a driver latency under a second [s], got "
                             f"{self.camera_delay}")
        for name in ("ego_x_range", "ego_y_range"):
            low, high = getattr(self, name)
            if not low < high:
                raise ValueError(f"labels.window.{name} must be (low, high) with low < high [m], got {(low, high)}")

    @property
    def horizon(self) -> float:
        """Latest frame offset [s]: a window waits this long after its current sweep."""
        return max(self.frame_offsets)

    @property
    def lookback(self) -> float:
        """Earliest offset of any frame or input [s] (<= 0)."""
        return min(min(self.frame_offsets), min(self.input_offsets))


@dataclass(frozen=True)
class LabelsConfig:
    """The ``labels`` YAML section."""

    flow: FlowConfig = field(default_factory=FlowConfig)
    ground: GroundConfig = field(default_factory=GroundConfig)
    mask: MaskConfig = field(default_factory=MaskConfig)
    pieces: PiecesConfig = field(default_factory=PiecesConfig)
    window: WindowConfig = field(default_factory=WindowConfig)
