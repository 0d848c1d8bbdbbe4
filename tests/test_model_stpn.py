"""STPN backbone, motion head, builders, zero-flow baseline and the inference fast path."""

import numpy as np
import pytest
import torch

from selfsup_motion_ros.core.bev import GridConfig
from selfsup_motion_ros.model.builder import (
    ZeroFlowModel, build_model, motionnet, occupancy_motionnet, pillar_motionnet, zero_flow_model,
)
from selfsup_motion_ros.model.config import ModelConfig
from selfsup_motion_ros.model.export import fold_batchnorm, prepare_for_inference
from selfsup_motion_ros.model.inputs import pack_sweeps
from selfsup_motion_ros.model.stpn import STPN

GRID = GridConfig(x_range=(-4.0, 4.0), y_range=(-4.0, 4.0), cell_size=0.25)


def _count(module):
    return sum(p.numel() for p in module.parameters())


def test_parameter_count_matches_motionnet():
    # MotionNet reports ~7.9M parameters (13 height bins, 5 sweeps).
    assert 7.85e6 < _count(motionnet(in_channels=13, num_frames=5)) < 7.95e6
    small = _count(motionnet(in_channels=13, num_frames=5, width_mult=0.25))
    assert small < _count(motionnet(in_channels=13, num_frames=5)) / 10


def test_temporal_kernels_follow_frames():
    assert STPN(in_channels=4, num_frames=3, width_mult=0.25).temporal1[0].kernel_size == (1, 1, 1)
    assert STPN(in_channels=4, num_frames=5, width_mult=0.25).temporal1[0].kernel_size == (3, 1, 1)
    with pytest.raises(ValueError, match="num_frames >= 3"):
        STPN(in_channels=4, num_frames=2)


def test_motionnet_output_layout_and_gradient():
    torch.manual_seed(0)
    net = motionnet(in_channels=6, num_frames=3, width_mult=0.25, horizons_s=(0.5, 1.0, -0.5))
    bev = torch.randn(2, 3, 6, 32, 48)
    flow = net(bev)
    assert flow.shape == (2, 3, 2, 32, 48)
    flow[:, 1, 0].sum().backward()
    assert all(p.grad is not None for p in net.parameters())
    with pytest.raises(ValueError, match=r"\(B, 3, 6, H, W\)"):
        net(torch.randn(1, 3, 5, 32, 32))
    with pytest.raises(ValueError, match="divisible by 16"):
        net(torch.randn(1, 3, 6, 30, 32))


def test_builders_end_to_end():
    rng = np.random.default_rng(0)
    sweeps = [[rng.uniform(-4, 4, (300, 4)).astype(np.float32) for _ in range(5)]]
    points, frame_index = pack_sweeps(sweeps)
    occ = occupancy_motionnet(grid=GRID, num_frames=5, width_mult=0.25, horizons_s=(0.5,))
    assert occ(points, frame_index, 1).shape == (1, 1, 2, 32, 32)
    cfg = ModelConfig(width_mult=0.25, pillar_channels=8)
    model = build_model(cfg, GRID)
    assert model.horizons_s == (0.5, 1.0, -0.5)
    three = [s[:3] for s in sweeps]
    assert model(*pack_sweeps(three), 1).shape == (1, 3, 2, 32, 32)


def test_zero_flow_model_is_zero_and_trainable_shape():
    zero = zero_flow_model(ModelConfig(), GRID)
    assert isinstance(zero, ZeroFlowModel)
    out = zero(torch.zeros(5, 4), torch.zeros(5, dtype=torch.long), 2)
    assert out.shape == (2, 3, 2, 32, 32) and out.abs().sum() == 0
    opt = torch.optim.AdamW(zero.parameters(), lr=0.1)
    (out.sum() + 1.0).backward()
    opt.step()
    assert zero(torch.zeros(5, 4), torch.zeros(5, dtype=torch.long), 2).abs().sum() == 0


def _trained_like(model):
    """Give every BatchNorm non-trivial statistics so folding is really tested."""
    gen = torch.Generator().manual_seed(0)
    for m in model.modules():
        if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
            m.running_mean.copy_(torch.randn(m.num_features, generator=gen) * 0.1)
            m.running_var.copy_(torch.rand(m.num_features, generator=gen) + 0.5)
            m.weight.data.copy_(torch.rand(m.num_features, generator=gen) + 0.5)
            m.bias.data.copy_(torch.randn(m.num_features, generator=gen) * 0.1)
    return model.eval()


def test_prepare_for_inference_matches_eager():
    torch.manual_seed(0)
    rng = np.random.default_rng(1)
    model = _trained_like(pillar_motionnet(grid=GRID, pillar_channels=8, width_mult=0.25))
    points, frame_index = pack_sweeps([[rng.uniform(-4, 4, (300, 4)).astype(np.float32) for _ in range(3)]])
    with torch.no_grad():
        ref = model(points, frame_index, 1)
    folded = prepare_for_inference(model, fold_bn=True, channels_last=True)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in folded.modules())
    assert torch.allclose(folded(points, frame_index, 1), ref, atol=1e-4)
    bf16 = prepare_for_inference(model, dtype=torch.bfloat16)
    out = bf16(points, frame_index, 1)
    assert out.dtype == torch.float32 and (out - ref).abs().max() < 0.1 * ref.abs().max() + 1e-3
    # The original model is untouched.
    assert any(isinstance(m, torch.nn.BatchNorm2d) for m in model.modules())
    with pytest.raises(ValueError, match="eval mode"):
        fold_batchnorm(model.train())
    with pytest.raises(ValueError, match="dtype"):
        prepare_for_inference(model, dtype=torch.float16)


def test_state_head_zeroes_cells_it_holds_still_and_trains_ungated():
    torch.manual_seed(0)
    net = motionnet(in_channels=6, num_frames=3, width_mult=0.25, horizons_s=(0.5, 1.0), motion_state=True,
                    state_threshold=0.5)
    bev = torch.randn(2, 3, 6, 32, 32)
    flow, logit = net(bev, with_state=True)
    assert flow.shape == (2, 2, 2, 32, 32) and logit.shape == (2, 32, 32)
    (flow.sum() + logit.sum()).backward()
    assert all(p.grad is not None for p in net.parameters())
    with torch.no_grad():  # the state head's bias decides: far below the threshold every cell is still
        net.state_head.out.bias.fill_(-50.0)
        assert torch.count_nonzero(net(bev)) == 0
        net.state_head.out.bias.fill_(50.0)
        assert torch.equal(net(bev), net(bev, with_state=True)[0])
        net.state_head.out.bias.zero_()
        flow, logit = net(bev, with_state=True)
        gated = net(bev)
        assert torch.equal(gated, flow * (logit >= 0)[:, None, None])  # threshold 0.5 = logit 0
    with pytest.raises(ValueError, match="state_threshold must be a probability"):
        motionnet(in_channels=6, num_frames=3, motion_state=True, state_threshold=1.0)
    with pytest.raises(ValueError, match="with_state needs a model with a motion-state head"):
        motionnet(in_channels=6, num_frames=3)(bev, with_state=True)


def test_state_head_gates_the_inference_copy_and_builds_from_config():
    rng = np.random.default_rng(1)
    sweeps = [[rng.uniform(-4, 4, (300, 4)).astype(np.float32) for _ in range(3)]]
    model = build_model(ModelConfig(width_mult=0.25, pillar_channels=8, motion_state=True), GRID).eval()
    assert model.has_state_head and not build_model(ModelConfig(width_mult=0.25), GRID).has_state_head
    with torch.no_grad():
        model.net.state_head.out.bias.fill_(-50.0)
    fast = prepare_for_inference(model)
    assert torch.count_nonzero(fast(*pack_sweeps(sweeps), 1)) == 0
    with pytest.raises(ValueError, match="model.state_threshold"):
        ModelConfig(motion_state=True, state_threshold=0.0)
