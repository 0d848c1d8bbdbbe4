"""Config sections of the model (``model:``) and of the training losses (``loss:``).

Defaults follow the paper (AAAI-24, section 3 and 4.1); the original code's differing behaviour is offered as options.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from selfsup_motion_ros.core.checks import require

ENCODERS = ("pillars", "occupancy")
CHAMFER_FORMS = ("symmetric_squared", "forward_l1")
REGISTRATION_NORMS = ("squared", "l1")
REGISTRATION_AVERAGES = ("points", "cells")


def _check_range(name: str, value: tuple[float, float]) -> None:
    if not value[1] > value[0]:
        raise ValueError(f"{name} must be (low, high) with high > low, got {value}")


@dataclass(frozen=True)
class RegistrationConfig:
    """Settings of the cluster registration (the ``loss.registration`` config section).

    Attributes:
        cell_m: cell of the registration's BEV images [m] (clusters and distance maps).
        max_speed_mps: the search covers shifts up to this speed [m/s] in x and y.
        clip_m: nearest-neighbour distances are clipped here [m] (points with no counterpart cost a constant).
        accept_m: a cluster is labelled only when its best score (mean clipped distance forward plus backward) is at
            most twice this [m].
        min_cells: clusters with fewer occupied cells are left unlabelled (too little shape to match).
        margin: the best score must be below ``margin`` x the best score farther than two cells from it.
        still_mps: a pseudo-dynamic cluster registered slower than this [m/s] is still: optical flow called it
            dynamic, the LiDAR sweeps say it stays put (``model.losses.still_points``; 0 = off, the labels as
            they are).
        unlabelled_targets: the later frames' points that no camera labelled (far, unseen or disputed: "ignore")
            count as possible counterparts of a moving cluster, with the dynamic ones; only static-labelled points
            are left out. Beyond 20 m about a fifth of the points is unlabelled in the synthetic scenes, and a
            cluster whose counterparts are unlabelled in the later frames scores as a poor match (no label).
    """

    cell_m: float = 0.5
    max_speed_mps: float = 20.0
    clip_m: float = 2.0
    accept_m: float = 0.6
    min_cells: int = 3
    margin: float = 0.7
    still_mps: float = 0.0
    unlabelled_targets: bool = False

    def __post_init__(self) -> None:
        require("loss.registration.", "> 0", cell_m=self.cell_m, max_speed_mps=self.max_speed_mps,
                clip_m=self.clip_m, accept_m=self.accept_m, margin=self.margin)
        require("loss.registration.", ">= 0", still_mps=self.still_mps)
        require("loss.registration.", ">= 1", min_cells=self.min_cells)


@dataclass(frozen=True)
class ModelConfig:
    """BEV encoder + STPN backbone + motion head.

    Attributes:
        encoder: ``pillars`` (paper: pillar feature net per frame) or ``occupancy`` (MotionNet: binary height bins).
        num_frames: input sweeps per window, oldest first, the last one is the current sweep (paper 3, MotionNet 5).
        frame_interval_s: spacing of the input sweeps [s] (paper 0.5, MotionNet 0.2).
        pillar_channels: output channels of the pillar feature net (paper 32).
        max_points_per_pillar: points kept per pillar (paper 20).
        height_bin_size: occupancy height bin [m] (MotionNet 0.4, 13 bins over the grid's z range).
        width_mult: scales every STPN channel count (1.0 = MotionNet; e.g. 0.25 for small CPU runs).
        horizons_s: predicted displacement horizons [s]; negative = backward (paper +0.5, +1.0, -0.5).
        remove_ego_points: drop points on the ego vehicle before encoding.
        ego_x_range, ego_y_range: the ego-vehicle box [m] in the ego frame (base_link: x forward, y left). The
            paper's box [-0.8, 0.8] x [-1.5, 2.5] m is given in nuScenes LiDAR axes (x right, y forward); these
            defaults are the same box in base_link axes.
        head_speed_mps: one unit of the motion head's raw output is |horizon| x this speed [m/s] (0 = plain metres,
            as MotionNet and checkpoints made before it). About the speed of traffic (10 m/s) lets a small head learn
            fast motion in tens of steps instead of thousands (``model.heads.MotionHead``).
        motion_state: add MotionNet's motion-state head; cells it holds still (probability of moving below
            ``state_threshold``) predict zero displacement. Trained by ``loss.state_weight`` on the pseudo
            static/dynamic mask (self-supervised) or on the ground truth (supervised).
        ground_still_share: at inference, cells of which at least this share of the current sweep's points is
            ground (``labels.ground``'s estimate, LiDAR only) predict zero displacement: the ground does not move,
            as the pseudo labels take it, and the network blurs the motion of an object into the road cells
            beside it (docs/results.md); 0 = off, 1 = cells whose points are all ground.
        device: ``cpu`` or ``cuda`` (or ``cuda:N``).
    """

    encoder: Literal["pillars", "occupancy"] = "pillars"
    num_frames: int = 3
    frame_interval_s: float = 0.5
    pillar_channels: int = 32
    max_points_per_pillar: int = 20
    height_bin_size: float = 0.4
    width_mult: float = 1.0
    horizons_s: tuple[float, ...] = (0.5, 1.0, -0.5)
    remove_ego_points: bool = True
    ego_x_range: tuple[float, float] = (-1.5, 2.5)
    ego_y_range: tuple[float, float] = (-0.8, 0.8)
    head_speed_mps: float = 0.0
    motion_state: bool = False
    state_threshold: float = 0.5
    ground_still_share: float = 1.0
    device: str = "cpu"

    def __post_init__(self) -> None:
        if self.encoder not in ENCODERS:
            raise ValueError(f"model.encoder must be one of {ENCODERS}, got {self.encoder!r}")
        if self.num_frames < 3:
            raise ValueError(f"model.num_frames must be >= 3 (STPN's two temporal convs), got {self.num_frames}")
        require("model.", "> 0", frame_interval_s=self.frame_interval_s, height_bin_size=self.height_bin_size,
                width_mult=self.width_mult)
        require("model.", ">= 0", head_speed_mps=self.head_speed_mps)
        if not 0.0 < self.state_threshold < 1.0:
            raise ValueError(f"model.state_threshold must be a probability in (0, 1), got {self.state_threshold}")
        if not 0.0 <= self.ground_still_share <= 1.0:
            raise ValueError(f"model.ground_still_share must be in [0, 1], got {self.ground_still_share}")
        require("model.", ">= 1", pillar_channels=self.pillar_channels,
                max_points_per_pillar=self.max_points_per_pillar)
        if not self.horizons_s or any(h == 0 for h in self.horizons_s):
            raise ValueError(f"model.horizons_s must be non-empty and non-zero [s], got {self.horizons_s}")
        if len(set(self.horizons_s)) != len(self.horizons_s):
            raise ValueError(f"model.horizons_s has duplicates: {self.horizons_s}")
        _check_range("model.ego_x_range", self.ego_x_range)
        _check_range("model.ego_y_range", self.ego_y_range)
        if not (self.device == "cpu" or self.device.startswith("cuda")):
            raise ValueError(f"model.device must be 'cpu' or 'cuda[:N]', got {self.device!r}")

    @property
    def ego_box(self) -> tuple[float, float, float, float] | None:
        """(x_min, x_max, y_min, y_max) of the ego vehicle [m], or None when ego points are kept."""
        if not self.remove_ego_points:
            return None
        return (*self.ego_x_range, *self.ego_y_range)

    @property
    def input_offsets_s(self) -> tuple[float, ...]:
        """Offsets of the input sweeps from the current one [s], oldest first (paper: -1.0, -0.5, 0.0)."""
        n, dt = self.num_frames, self.frame_interval_s
        return tuple(round(-(n - 1 - i) * dt, 9) for i in range(n))


@dataclass(frozen=True)
class LossConfig:
    """Self-supervised training losses (paper Eq. 1-7) and their ablation switches.

    A weight of 0 switches that loss off (it is then not computed).

    Attributes:
        frames: predicted frames the losses use, in units of ``frame_interval_s`` (paper: -1, +1, +2 at 0.5 s).
        frame_interval_s: time of one frame step [s]; frame t is predicted by the model horizon t * interval.
        chamfer_form: ``symmetric_squared`` (the default, paper Eq. 1) or ``forward_l1`` (the original code:
            predicted -> target only, L1 distance, predicted z set to 0). On the prepared data set, with pseudo
            labels, the loss at the true motion is 60% below its value at zero flow for the symmetric form and 27%
            below for the one-directional form, which trained into zero flow (docs/results.md, the ladder).
        chamfer_reduction: ``mean`` over each direction's points (default; keeps the loss independent of the point
            count so the paper's weights balance) or ``sum`` (Eq. 1 literally).
        chamfer_max_distance: > 0 clips each nearest-neighbour distance of the Chamfer at this many metres (0 = the
            paper's unclipped Eq. 1). On 20 windows of the prepared data set, in crops, the squared Chamfer at the
            true motion is 0.94 of its zero-flow value with pseudo labels (0.85 with oracle labels): the pairs with
            no true counterpart dominate it. Clipped at 2 m the ratio is 0.59 (0.51): a signal that points at
            the motion (docs/method.md).
        masked_chamfer: Chamfer on pseudo-dynamic points plus the static term (paper); false = plain Chamfer on all
            points and no static term (ablation "none").
        chamfer_weight: lambda_mc (1). static_weight: weight of L_static inside L_mc (1 in Eq. 2).
        rigidity_weight: lambda_pr (0.1). temporal_weight: lambda_tc (0.4).
        smooth_weight: neighbourhood smoothness of the supplement (ablation; 0 = off).
        smooth_neighbours: k of the smoothness loss's k nearest neighbours in frame 0.
        registration_weight: weight of the cluster-registration term (0 = off, the paper): the distance
            (``registration_norm``) between each registered dynamic point's predicted flow and its cluster's registered translation at that frame
            (``model.registration``). The Chamfer's gradient reaches only neighbours within its clip distance; the
            registration searches every shift up to ``registration.max_speed_mps``, so fast objects get a signal
            from zero flow (docs/results.md, "The loss's own optimum").
        registration_norm: ``squared`` (squared distance [m^2], default) or ``l1`` [m] of that term.
        registration_average: ``points`` (each registered point counts once) or ``cells`` (each BEV cell with a
            registered point counts once, as MotionNet's protocol scores cells): a close car has ten times the
            points per cell of one 25 m away, so averaged over points the far objects hardly take part.
        registration: the search's settings.
        target_margin: the loss frames other than the current one cut to the grid grown by this many metres
            before the losses see them, as windows labelled with that ``labels.window.target_margin`` would have
            them (null = as labelled; a margin beyond the labelled one leaves the frames as they are). The
            Chamfer sees only points on the grid either way: the margin acts on the cluster registration. Trains
            a data set labelled with a margin as if it had a smaller one (the control of the margin's effect).
        state_weight: weight of the motion-state term (needs ``model.motion_state``; 0 = off, the paper): balanced
            binary cross-entropy of the state head against the frame-0 cells' pseudo states, a cell moving when
            at least ``state_dynamic_fraction`` of its labelled points are pseudo-dynamic (the original code's
            pillar rule: static when more than 60% of its points are).
        state_registered_only: with the registration term on, the state head learns "moving" only from points
            whose cluster the registration found moving: pseudo-dynamic points without a registration (ambiguous,
            poorly matched or tiny clusters, where most of optical flow's false positives are) give it no label.
    """

    frames: tuple[int, ...] = (1, 2, -1)
    frame_interval_s: float = 0.5
    chamfer_form: Literal["symmetric_squared", "forward_l1"] = "symmetric_squared"
    chamfer_reduction: Literal["mean", "sum"] = "mean"
    chamfer_max_distance: float = 0.0
    masked_chamfer: bool = True
    chamfer_weight: float = 1.0
    static_weight: float = 1.0
    rigidity_weight: float = 0.1
    temporal_weight: float = 0.4
    smooth_weight: float = 0.0
    smooth_neighbours: int = 8
    registration_weight: float = 0.0
    registration_norm: Literal["squared", "l1"] = "squared"
    registration_average: Literal["points", "cells"] = "points"
    registration: RegistrationConfig = field(default_factory=RegistrationConfig)
    state_weight: float = 0.0
    state_dynamic_fraction: float = 0.4
    state_registered_only: bool = False
    target_margin: float | None = None

    def __post_init__(self) -> None:
        if not self.frames or 0 in self.frames or len(set(self.frames)) != len(self.frames):
            raise ValueError(f"loss.frames must be distinct non-zero frame offsets, got {self.frames}")
        require("loss.", "> 0", frame_interval_s=self.frame_interval_s)
        if self.chamfer_form not in CHAMFER_FORMS:
            raise ValueError(f"loss.chamfer_form must be one of {CHAMFER_FORMS}, got {self.chamfer_form!r}")
        if self.chamfer_reduction not in ("mean", "sum"):
            raise ValueError(f"loss.chamfer_reduction must be 'mean' or 'sum', got {self.chamfer_reduction!r}")
        require("loss.", ">= 0", chamfer_max_distance=self.chamfer_max_distance, chamfer_weight=self.chamfer_weight, static_weight=self.static_weight,
                rigidity_weight=self.rigidity_weight, temporal_weight=self.temporal_weight,
                smooth_weight=self.smooth_weight, registration_weight=self.registration_weight,
                state_weight=self.state_weight)
        if not 0.0 < self.state_dynamic_fraction <= 1.0:
            raise ValueError(f"loss.state_dynamic_fraction must be in (0, 1], got {self.state_dynamic_fraction}")
        if self.registration_norm not in REGISTRATION_NORMS:
            raise ValueError(f"loss.registration_norm must be one of {REGISTRATION_NORMS}, got "
                             f"{self.registration_norm!r}")
        if self.registration_average not in REGISTRATION_AVERAGES:
            raise ValueError(f"loss.registration_average must be one of {REGISTRATION_AVERAGES}, got "
                             f"{self.registration_average!r}")
        require("loss.", ">= 1", smooth_neighbours=self.smooth_neighbours)
        if self.target_margin is not None and not self.target_margin >= 0:
            raise ValueError(f"loss.target_margin must be null or >= 0 m, got {self.target_margin}")
