"""Motion head: STPN features -> displacement (x, y) [m] of every cell at each horizon."""

from __future__ import annotations

import torch
from torch import nn

from selfsup_motion_ros.model.stpn import conv3x3


class MotionHead(nn.Module):
    """3x3 conv + BN + ReLU then 1x1 conv to 2 * K channels, returned as (B, K, 2, H, W).

    Args (keyword-only):
        in_channels: STPN output channels. num_horizons: K. hidden_channels: of the 3x3 conv (MotionNet 32).
        output_scale: (K,) metres per unit of each horizon's raw output (None: 1 m, MotionNet's plain
            displacement). A unit near one speed of traffic (e.g. |horizon| x 10 m/s) lets a freshly initialised
            head reach the 5-20 m that fast objects move in a second within tens of steps, not thousands: its
            1x1 weights start near 0.1 and Adam moves them by about the learning rate per step.
    """

    def __init__(self, *, in_channels: int, num_horizons: int, hidden_channels: int = 32,
                 output_scale: tuple[float, ...] | None = None) -> None:
        super().__init__()
        if output_scale is not None and (len(output_scale) != num_horizons or min(output_scale) <= 0):
            raise ValueError(f"output_scale must be {num_horizons} positive metres per unit, got {output_scale}")
        self.num_horizons = num_horizons
        self.hidden = conv3x3(in_channels, hidden_channels)
        self.out = nn.Conv2d(hidden_channels, 2 * num_horizons, 1)
        scale = torch.tensor(output_scale or (1.0,) * num_horizons, dtype=torch.float32)
        self.register_buffer("output_scale", scale.repeat_interleave(2)[None, :, None, None], persistent=False)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        """features: (B, C, H, W) -> (B, K, 2, H, W) displacement [m], channel 0 along +x (columns), 1 along +y
        (rows)."""
        flow = self.out(self.hidden(features)) * self.output_scale
        return flow.reshape(flow.shape[0], self.num_horizons, 2, *flow.shape[2:])


class StateHead(nn.Module):
    """Motion-state head (MotionNet's): 3x3 conv + BN + ReLU then 1x1 conv to one logit that a cell moves.

    Args (keyword-only):
        in_channels: STPN output channels. hidden_channels: of the 3x3 conv (MotionNet 32).
    """

    def __init__(self, *, in_channels: int, hidden_channels: int = 32) -> None:
        super().__init__()
        self.hidden = conv3x3(in_channels, hidden_channels)
        self.out = nn.Conv2d(hidden_channels, 1, 1)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        """features: (B, C, H, W) -> (B, H, W) logit that the cell moves."""
        return self.out(self.hidden(features))[:, 0]
