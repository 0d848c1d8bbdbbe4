"""Motion head: STPN features -> displacement (x, y) [m] of every cell at each horizon."""

from __future__ import annotations

import torch
from torch import nn

from selfsup_motion_ros.model.stpn import conv3x3


class MotionHead(nn.Module):
    """3x3 conv + BN + ReLU then 1x1 conv to 2 * K channels, returned as (B, K, 2, H, W).

    Args (keyword-only):
        in_channels: STPN output channels. num_horizons: K. hidden_channels: of the 3x3 conv (MotionNet 32).
    """

    def __init__(self, *, in_channels: int, num_horizons: int, hidden_channels: int = 32) -> None:
        super().__init__()
        self.num_horizons = num_horizons
        self.hidden = conv3x3(in_channels, hidden_channels)
        self.out = nn.Conv2d(hidden_channels, 2 * num_horizons, 1)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        """features: (B, C, H, W) -> (B, K, 2, H, W) displacement, channel 0 along +x (columns), 1 along +y (rows)."""
        flow = self.out(self.hidden(features))
        return flow.reshape(flow.shape[0], self.num_horizons, 2, *flow.shape[2:])
