"""MotionNet's spatio-temporal pyramid network (STPN): (B, T, C, H, W) BEV sweeps -> (B, 32w, H, W) features.

Layer table (channels at width 1; every conv 3x3 + BatchNorm + ReLU):
    pre            C->32, 32->32 per sweep                           H
    stage 1        32->64 s2, 64->64, temporal conv (T-2, 1, 1)      H/2   (T = 5 -> 3 sweeps; T = 3: kernel 1)
    stage 2        64->128 s2, 128->128, temporal conv (3, 1, 1)     H/4   (3 sweeps -> 1)
    stage 3        128->256 s2, 256->256                              H/8
    stage 4        256->512 s2, 512->512                              H/16
    decoder        nearest x2, concat the same-scale skip (skips of the pre/stage-1 levels max-pooled over
                   time): 768->256, 256->256; 384->128, 128->128; 192->64, 64->64; 96->32, 32->32.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

BASE_CHANNELS = (32, 64, 128, 256, 512)


def scaled(channels: int, width_mult: float) -> int:
    """Channel count times the width multiplier, at least 1."""
    return max(1, int(round(channels * width_mult)))


class ConvBlock(nn.Sequential):
    """Conv (2D or 3D, no bias) + BatchNorm + ReLU; ``model.export.fold_batchnorm`` folds the norm into the conv."""

    def __init__(self, conv: nn.Conv2d | nn.Conv3d) -> None:
        norm = nn.BatchNorm2d(conv.out_channels) if isinstance(conv, nn.Conv2d) else nn.BatchNorm3d(conv.out_channels)
        super().__init__(conv, norm, nn.ReLU(inplace=True))


def conv3x3(in_channels: int, out_channels: int, *, stride: int = 1) -> ConvBlock:
    return ConvBlock(nn.Conv2d(in_channels, out_channels, 3, stride=stride, padding=1, bias=False))


def temporal_conv(channels: int, *, kernel: int) -> ConvBlock:
    """(kernel, 1, 1) conv over time without padding: T sweeps -> T - kernel + 1."""
    return ConvBlock(nn.Conv3d(channels, channels, (kernel, 1, 1), bias=False))


class STPN(nn.Module):
    """The STPN backbone.

    Args (keyword-only):
        in_channels: C of each input sweep (pillar features 32, occupancy height bins 13).
        num_frames: T >= 3 input sweeps. width_mult: scales every channel count (1.0 = MotionNet).
    """

    def __init__(self, *, in_channels: int, num_frames: int, width_mult: float = 1.0) -> None:
        super().__init__()
        if num_frames < 3:
            raise ValueError(f"STPN needs num_frames >= 3 for its two temporal convs, got {num_frames}")
        c0, c1, c2, c3, c4 = (scaled(c, width_mult) for c in BASE_CHANNELS)
        self.in_channels = in_channels
        self.num_frames = num_frames
        self.out_channels = c0
        self.pre = nn.Sequential(conv3x3(in_channels, c0), conv3x3(c0, c0))
        self.stage1 = nn.Sequential(conv3x3(c0, c1, stride=2), conv3x3(c1, c1))
        self.temporal1 = temporal_conv(c1, kernel=num_frames - 2)
        self.stage2 = nn.Sequential(conv3x3(c1, c2, stride=2), conv3x3(c2, c2))
        self.temporal2 = temporal_conv(c2, kernel=3)
        self.stage3 = nn.Sequential(conv3x3(c2, c3, stride=2), conv3x3(c3, c3))
        self.stage4 = nn.Sequential(conv3x3(c3, c4, stride=2), conv3x3(c4, c4))
        self.up3 = nn.Sequential(conv3x3(c4 + c3, c3), conv3x3(c3, c3))
        self.up2 = nn.Sequential(conv3x3(c3 + c2, c2), conv3x3(c2, c2))
        self.up1 = nn.Sequential(conv3x3(c2 + c1, c1), conv3x3(c1, c1))
        self.up0 = nn.Sequential(conv3x3(c1 + c0, c0), conv3x3(c0, c0))

    def forward(self, bev: torch.Tensor) -> torch.Tensor:
        """bev: (B, T, C, H, W) with H, W divisible by 16 -> (B, out_channels, H, W)."""
        if bev.ndim != 5 or bev.shape[1] != self.num_frames or bev.shape[2] != self.in_channels:
            raise ValueError(f"STPN input must be (B, {self.num_frames}, {self.in_channels}, H, W), "
                             f"got {tuple(bev.shape)}")
        if bev.shape[3] % 16 or bev.shape[4] % 16:
            raise ValueError(f"STPN input H, W must be divisible by 16, got {tuple(bev.shape[3:])}")
        batch = bev.shape[0]
        # Channels-last weights (model.export.prepare_for_inference) want channels-last activations.
        fmt = torch.channels_last if self._channels_last() else torch.contiguous_format
        x0 = self.pre(bev.reshape(-1, *bev.shape[2:]).contiguous(memory_format=fmt))
        x1 = self._temporal(self.temporal1, self.stage1(x0), batch, fmt)
        x2 = self._temporal(self.temporal2, self.stage2(x1), batch, fmt)
        x3 = self.stage3(x2)
        x4 = self.stage4(x3)
        skip0 = self._max_over_time(x0, batch)
        skip1 = self._max_over_time(x1, batch)
        y = self.up3(self._up_cat(x4, x3))
        y = self.up2(self._up_cat(y, x2))
        y = self.up1(self._up_cat(y, skip1))
        return self.up0(self._up_cat(y, skip0))

    def _channels_last(self) -> bool:
        weight = self.pre[0][0].weight
        return weight.is_contiguous(memory_format=torch.channels_last) and not weight.is_contiguous()

    @staticmethod
    def _temporal(block: ConvBlock, x: torch.Tensor, batch: int, fmt: torch.memory_format) -> torch.Tensor:
        """(B * T, C, h, w) -> temporal conv over T -> (B * T', C, h, w)."""
        x5 = x.reshape(batch, -1, *x.shape[1:]).transpose(1, 2)
        y = block(x5).transpose(1, 2)
        return y.reshape(-1, *y.shape[2:]).contiguous(memory_format=fmt)

    @staticmethod
    def _max_over_time(x: torch.Tensor, batch: int) -> torch.Tensor:
        return x.reshape(batch, -1, *x.shape[1:]).amax(dim=1)

    @staticmethod
    def _up_cat(low: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        return torch.cat([F.interpolate(low, scale_factor=2.0, mode="nearest"), skip], dim=1)
