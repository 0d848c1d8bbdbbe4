"""Inference fast paths for the predictor: BatchNorm folding, channels-last convs, bf16 autocast, torch.compile.

``prepare_for_inference`` returns an eval-only copy; the trained model is left untouched. Folding is exact up to
float rounding; bf16 trades about 1e-2 m of displacement for speed on CPUs with native bf16 (AMX / AVX512-BF16).
"""

from __future__ import annotations

import copy

import torch
from torch import nn

from selfsup_motion_ros.core.bev import GridConfig
from selfsup_motion_ros.model.builder import BevMotionModel
from selfsup_motion_ros.model.pillars import PillarFeatureNet
from selfsup_motion_ros.model.stpn import ConvBlock


def _folded_scale_shift(norm: nn.modules.batchnorm._BatchNorm) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-channel (scale, shift) with norm(x) = scale * x + shift in eval mode."""
    scale = norm.weight / torch.sqrt(norm.running_var + norm.eps)
    return scale, norm.bias - norm.running_mean * scale


@torch.no_grad()
def _fold_conv_block(block: ConvBlock) -> None:
    conv, norm = block[0], block[1]
    if isinstance(norm, nn.Identity):
        return
    scale, shift = _folded_scale_shift(norm)
    conv.weight.mul_(scale.reshape(-1, *([1] * (conv.weight.ndim - 1))))
    bias = shift if conv.bias is None else conv.bias * scale + shift
    conv.bias = nn.Parameter(bias.clone())
    block[1] = nn.Identity()


@torch.no_grad()
def _fold_pillar_net(encoder: PillarFeatureNet) -> None:
    if isinstance(encoder.norm, nn.Identity):
        return
    scale, shift = _folded_scale_shift(encoder.norm)
    linear = nn.Linear(encoder.linear.in_features, encoder.linear.out_features, bias=True)
    linear.weight.copy_(encoder.linear.weight * scale[:, None])
    linear.bias.copy_(shift if encoder.linear.bias is None else encoder.linear.bias * scale + shift)
    encoder.linear = linear.to(encoder.linear.weight.device)
    encoder.norm = nn.Identity()


def fold_batchnorm(model: nn.Module) -> nn.Module:
    """Fold every eval-mode BatchNorm of ``model`` (conv blocks and the pillar net) into the preceding layer, in place.

    Only valid for inference: the running statistics become constants. Returns ``model``.
    """
    if model.training:
        raise ValueError("fold_batchnorm needs a model in eval mode (call model.eval() first)")
    for module in model.modules():
        if isinstance(module, ConvBlock):
            _fold_conv_block(module)
        elif isinstance(module, PillarFeatureNet):
            _fold_pillar_net(module)
    return model


class InferenceModel(nn.Module):
    """Eval-only wrapper: the encoder runs in float32, the STPN + head optionally under bf16 autocast.

    Same call as ``BevMotionModel``; returns float32 (B, K, 2, H, W) displacement without autograd.
    """

    def __init__(self, model: BevMotionModel, *, autocast_dtype: torch.dtype | None, compiled_net: nn.Module | None
                 ) -> None:
        super().__init__()
        self.model = model
        self.autocast_dtype = autocast_dtype
        self.net = compiled_net if compiled_net is not None else model.net

    @property
    def horizons_s(self) -> tuple[float, ...]:
        return self.model.horizons_s

    @property
    def grid(self) -> GridConfig:
        return self.model.grid

    @torch.inference_mode()
    def forward(self, points: torch.Tensor, frame_index: torch.Tensor, batch_size: int) -> torch.Tensor:
        bev = self.model.encoder(points, frame_index, batch_size)
        if self.autocast_dtype is None:
            return self.net(bev)
        with torch.autocast(device_type=bev.device.type, dtype=self.autocast_dtype):
            return self.net(bev).float()


def prepare_for_inference(model: BevMotionModel, *, dtype: torch.dtype = torch.float32, channels_last: bool = False,
                          fold_bn: bool = True, compile: bool = False) -> InferenceModel:
    """An eval-mode copy of ``model`` for the predictor.

    Args:
        model: a trained ``BevMotionModel`` (not modified).
        dtype: ``torch.float32`` or ``torch.bfloat16`` (autocast of the STPN + head; the output stays float32).
        channels_last: store 2D conv weights (and so activations) channels-last.
        fold_bn: fold BatchNorm into the preceding conv / linear layer.
        compile: wrap the STPN + head in ``torch.compile`` (needs a working C++ toolchain on CPU).
    """
    if dtype not in (torch.float32, torch.bfloat16):
        raise ValueError(f"dtype must be torch.float32 or torch.bfloat16, got {dtype}")
    fast = copy.deepcopy(model).eval()
    for parameter in fast.parameters():
        parameter.requires_grad_(False)
    if fold_bn:
        fold_batchnorm(fast)
    if channels_last:
        for module in fast.net.modules():
            if isinstance(module, nn.Conv2d):
                module.weight.data = module.weight.data.contiguous(memory_format=torch.channels_last)
    compiled = torch.compile(fast.net) if compile else None
    return InferenceModel(fast, autocast_dtype=None if dtype == torch.float32 else dtype, compiled_net=compiled)
