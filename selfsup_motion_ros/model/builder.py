"""Builders naming every hyperparameter, and the two models the trainer and predictor use.

``BevMotionModel`` = BEV encoder (pillars or occupancy) + STPN + motion head (+ optional motion-state head):
flat points of B windows -> (B, K, 2, H, W) displacement [m] at ``horizons_s``. ``ZeroFlowModel`` predicts zero motion everywhere (the
evaluation's baseline).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from selfsup_motion_ros.core.bev import GridConfig
from selfsup_motion_ros.model.config import ModelConfig
from selfsup_motion_ros.model.heads import MotionHead, StateHead
from selfsup_motion_ros.model.inputs import Crop
from selfsup_motion_ros.model.occupancy import OccupancyEncoder
from selfsup_motion_ros.model.pillars import PillarFeatureNet
from selfsup_motion_ros.model.stpn import STPN


class MotionNet(nn.Module):
    """STPN + motion head (+ motion-state head) on BEV input: (B, T, C, H, W) -> (B, K, 2, H, W).

    With a ``state_head`` the displacement of every cell whose moving probability is below ``state_threshold`` is
    set to zero, as MotionNet does with its state estimate: a still cell then predicts exactly no motion instead
    of the small, scattered displacements a regression head leaves on background.
    """

    def __init__(self, *, backbone: STPN, head: MotionHead, horizons_s: tuple[float, ...],
                 state_head: StateHead | None = None, state_threshold: float = 0.5) -> None:
        super().__init__()
        if head.num_horizons != len(horizons_s):
            raise ValueError(f"head predicts {head.num_horizons} horizons but horizons_s is {horizons_s}")
        if not 0.0 < state_threshold < 1.0:
            raise ValueError(f"state_threshold must be a probability in (0, 1), got {state_threshold}")
        self.backbone = backbone
        self.head = head
        self.state_head = state_head
        self.horizons_s = tuple(float(h) for h in horizons_s)
        self.state_threshold = float(state_threshold)

    @property
    def state_logit_threshold(self) -> float:
        """``state_threshold`` as a logit: the gate compares the head's raw output with it."""
        return math.log(self.state_threshold / (1.0 - self.state_threshold))

    def forward(self, bev: torch.Tensor, *, with_state: bool = False
                ) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
        """(B, T, C, H, W) -> displacement (B, K, 2, H, W) [m], still cells zeroed when there is a state head.

        ``with_state`` (training) returns the head's displacement ungated and the (B, H, W) moving logit."""
        features = self.backbone(bev)
        flow = self.head(features)
        if self.state_head is None:
            if with_state:
                raise ValueError("with_state needs a model with a motion-state head (model.motion_state)")
            return flow
        logit = self.state_head(features)
        if with_state:
            return flow, logit
        return flow * (logit >= self.state_logit_threshold)[:, None, None].to(flow.dtype)


def motionnet(*, in_channels: int, num_frames: int, width_mult: float = 1.0,
              horizons_s: tuple[float, ...] = (0.5, 1.0, -0.5), head_speed_mps: float = 0.0,
              motion_state: bool = False, state_threshold: float = 0.5) -> MotionNet:
    """MotionNet's STPN with a K-horizon motion head (width 1, 13 input channels, 5 frames: ~7.9M parameters).

    ``head_speed_mps`` > 0 makes one unit of the head's output |horizon| x that speed (see ``MotionHead``); 0 keeps
    MotionNet's plain metres. ``motion_state`` adds the motion-state head that zeroes cells it holds still
    (probability of moving < ``state_threshold``)."""
    backbone = STPN(in_channels=in_channels, num_frames=num_frames, width_mult=width_mult)
    scale = tuple(abs(h) * head_speed_mps for h in horizons_s) if head_speed_mps > 0 else None
    head = MotionHead(in_channels=backbone.out_channels, num_horizons=len(horizons_s),
                      hidden_channels=backbone.out_channels, output_scale=scale)
    state_head = (StateHead(in_channels=backbone.out_channels, hidden_channels=backbone.out_channels)
                  if motion_state else None)
    return MotionNet(backbone=backbone, head=head, horizons_s=horizons_s, state_head=state_head,
                     state_threshold=state_threshold)


class BevMotionModel(nn.Module):
    """Encoder + MotionNet: flat points -> (B, K, 2, H, W) displacement [m] at ``horizons_s``.

    Channel 0 of the displacement is along +x (grid columns), channel 1 along +y (grid rows); K follows ``horizons_s``.
    """

    def __init__(self, *, encoder: PillarFeatureNet | OccupancyEncoder, net: MotionNet) -> None:
        super().__init__()
        self.encoder = encoder
        self.net = net

    @property
    def horizons_s(self) -> tuple[float, ...]:
        return self.net.horizons_s

    @property
    def grid(self) -> GridConfig:
        return self.encoder.grid

    @property
    def has_state_head(self) -> bool:
        return self.net.state_head is not None

    def forward(self, points: torch.Tensor, frame_index: torch.Tensor, batch_size: int, *,
                crop: Crop | None = None, with_state: bool = False
                ) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
        """points: (N, 4) x, y, z [m], intensity; frame_index: (N,) b * T + t (see ``model.inputs``).

        With ``crop`` the output is (B, K, 2, S, S), each sample's crop window (training on crops); ``with_state``
        as in ``MotionNet.forward``. The encoder's scatter ops always run in float32; under autocast only the STPN
        and heads take the lower precision."""
        with torch.autocast(device_type=points.device.type, enabled=False):
            bev = self.encoder(points, frame_index, batch_size, crop=crop)
        return self.net(bev, with_state=with_state)


def pillar_motionnet(*, grid: GridConfig, num_frames: int = 3, pillar_channels: int = 32,
                     max_points_per_pillar: int = 20, width_mult: float = 1.0,
                     horizons_s: tuple[float, ...] = (0.5, 1.0, -0.5),
                     ego_box: tuple[float, float, float, float] | None = (-1.5, 2.5, -0.8, 0.8),
                     head_speed_mps: float = 0.0, motion_state: bool = False,
                     state_threshold: float = 0.5) -> BevMotionModel:
    """The paper's model: pillar feature net per keyframe + STPN + motion head (+ motion-state head)."""
    encoder = PillarFeatureNet(grid=grid, num_frames=num_frames, out_channels=pillar_channels,
                               max_points_per_pillar=max_points_per_pillar, ego_box=ego_box)
    net = motionnet(in_channels=pillar_channels, num_frames=num_frames, width_mult=width_mult, horizons_s=horizons_s,
                    head_speed_mps=head_speed_mps, motion_state=motion_state, state_threshold=state_threshold)
    return BevMotionModel(encoder=encoder, net=net)


def occupancy_motionnet(*, grid: GridConfig, num_frames: int = 5, height_bin_size: float = 0.4,
                        width_mult: float = 1.0, horizons_s: tuple[float, ...] = (0.5, 1.0, -0.5),
                        ego_box: tuple[float, float, float, float] | None = (-1.5, 2.5, -0.8, 0.8),
                        head_speed_mps: float = 0.0, motion_state: bool = False,
                        state_threshold: float = 0.5) -> BevMotionModel:
    """MotionNet's input: binary height-bin occupancy per sweep + STPN + motion head (+ motion-state head)."""
    encoder = OccupancyEncoder(grid=grid, num_frames=num_frames, height_bin_size=height_bin_size, ego_box=ego_box)
    net = motionnet(in_channels=encoder.out_channels, num_frames=num_frames, width_mult=width_mult,
                    horizons_s=horizons_s, head_speed_mps=head_speed_mps, motion_state=motion_state,
                    state_threshold=state_threshold)
    return BevMotionModel(encoder=encoder, net=net)


def build_model(config: ModelConfig, grid: GridConfig) -> BevMotionModel:
    """The model a ``model:`` config section describes, on ``config.device``."""
    if config.encoder == "pillars":
        model = pillar_motionnet(grid=grid, num_frames=config.num_frames, pillar_channels=config.pillar_channels,
                                 max_points_per_pillar=config.max_points_per_pillar, width_mult=config.width_mult,
                                 horizons_s=config.horizons_s, ego_box=config.ego_box,
                                 head_speed_mps=config.head_speed_mps, motion_state=config.motion_state,
                                 state_threshold=config.state_threshold)
    else:
        model = occupancy_motionnet(grid=grid, num_frames=config.num_frames, height_bin_size=config.height_bin_size,
                                    width_mult=config.width_mult, horizons_s=config.horizons_s,
                                    ego_box=config.ego_box, head_speed_mps=config.head_speed_mps,
                                    motion_state=config.motion_state, state_threshold=config.state_threshold)
    return model.to(config.device)


class ZeroFlowModel(nn.Module):
    """Predicts zero displacement for every cell and horizon; same call as ``BevMotionModel``.

    It holds one parameter that only scales zeros, so a trainer's optimiser and ``backward()`` work unchanged and the
    prediction stays exactly zero.
    """

    def __init__(self, *, grid: GridConfig, num_frames: int, horizons_s: tuple[float, ...]) -> None:
        super().__init__()
        self._grid = grid
        self.num_frames = num_frames
        self._horizons_s = tuple(float(h) for h in horizons_s)
        self.anchor = nn.Parameter(torch.zeros(()))

    @property
    def horizons_s(self) -> tuple[float, ...]:
        return self._horizons_s

    @property
    def grid(self) -> GridConfig:
        return self._grid

    def forward(self, points: torch.Tensor, frame_index: torch.Tensor, batch_size: int, *,
                crop: Crop | None = None) -> torch.Tensor:
        height, width = self._grid.shape if crop is None else (crop.size, crop.size)
        zeros = points.new_zeros(batch_size, len(self._horizons_s), 2, height, width)
        return zeros * self.anchor


def zero_flow_model(config: ModelConfig, grid: GridConfig) -> ZeroFlowModel:
    """The zero-motion baseline for a ``model:`` config section."""
    return ZeroFlowModel(grid=grid, num_frames=config.num_frames, horizons_s=config.horizons_s).to(config.device)


def model_for(config: ModelConfig, grid: GridConfig, *, zero_flow: bool = False) -> BevMotionModel | ZeroFlowModel:
    """The model of a ``model:`` section: MotionNet, or the zero-flow baseline (a ``zero``-mode run's checkpoint)."""
    return zero_flow_model(config, grid) if zero_flow else build_model(config, grid)
