"""BEV encoders: pillar feature net and occupancy, on small grids."""

import numpy as np
import pytest
import torch

from selfsup_motion_ros.core.bev import GridConfig
from selfsup_motion_ros.model.inputs import keep_mask, linear_cells, pack_sweeps
from selfsup_motion_ros.model.occupancy import OccupancyEncoder, num_height_bins
from selfsup_motion_ros.model.pillars import (PillarFeatureNet, pillar_max, pillar_point_features, point_linear,
                                              rank_in_pillar)

GRID = GridConfig(x_range=(-4.0, 4.0), y_range=(-4.0, 4.0), z_range=(-3.0, 2.0), cell_size=0.25)


def _sweeps(rng, batch=2, frames=3, n=400):
    return [[np.concatenate([rng.uniform(-5, 5, (n, 2)), rng.uniform(-3.5, 2.5, (n, 1)), rng.uniform(0, 1, (n, 1))],
                            axis=1).astype(np.float32) for _ in range(frames)] for _ in range(batch)]


def test_pack_sweeps_frame_index():
    rng = np.random.default_rng(0)
    windows = _sweeps(rng, batch=2, frames=3, n=5)
    points, frame_index = pack_sweeps(windows)
    assert points.shape == (30, 4) and points.dtype == torch.float32
    assert frame_index.tolist() == [i for i in range(6) for _ in range(5)]
    with pytest.raises(ValueError, match="window 1 has 2 sweeps"):
        pack_sweeps([windows[0], windows[1][:2]])


def test_linear_cells_match_grid_config():
    rng = np.random.default_rng(1)
    pts = rng.uniform(-3.99, 3.99, (500, 3)).astype(np.float32)
    assert np.array_equal(linear_cells(torch.from_numpy(pts), grid=GRID).numpy(), GRID.linear_cell_of(pts))


def test_keep_mask_crop_and_ego_box():
    pts = torch.tensor([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0], [0.0, 0.0, 2.5], [5.0, 0.0, 0.0], [2.0, 0.5, -1.0]])
    keep = keep_mask(pts, grid=GRID, ego_box=(-1.5, 2.5, -0.8, 0.8))
    assert keep.tolist() == [False, True, False, False, False]
    assert keep_mask(pts, grid=GRID, ego_box=None).tolist() == [True, True, False, False, True]


def test_rank_in_pillar_hand_case():
    pillar = torch.tensor([5, 2, 5, 5, 2])
    key = torch.tensor([0.3, 0.9, 0.1, 0.2, 0.4], dtype=torch.float64)
    assert rank_in_pillar(pillar, key).tolist() == [2, 1, 0, 1, 0]
    assert rank_in_pillar(pillar[:0], key[:0]).shape == (0,)


@pytest.mark.parametrize("num_pillars", [3, 49152, 8 * 5 * 256 * 256])  # up to a training batch of full grids
def test_rank_in_pillar_matches_per_pillar_sort(num_pillars):
    g = torch.Generator().manual_seed(num_pillars)
    pillar = torch.randint(0, num_pillars, (3000,), generator=g)
    key = torch.rand(3000, generator=g, dtype=torch.float64)
    rank = rank_in_pillar(pillar, key)
    for p in torch.unique(pillar)[:200]:
        rows = torch.nonzero(pillar == p).flatten()
        assert torch.equal(rank[rows[torch.argsort(key[rows])]], torch.arange(len(rows)))


def test_pillar_point_features_hand_case():
    # Two points in cell (row 16, col 17) of GRID: centre x = -4 + 17.5 * 0.25 = 0.375, y = 0.125.
    pts = torch.tensor([[0.3, 0.1, 1.0, 0.5], [0.4, 0.2, 0.0, 0.7]])
    cell = linear_cells(pts, grid=GRID)
    assert cell.tolist() == [16 * 32 + 17] * 2
    feats = pillar_point_features(pts, torch.zeros(2, dtype=torch.long), cell, num_pillars=1, grid=GRID)
    expected = torch.tensor([[0.3, 0.1, 1.0, 0.5, -0.05, -0.05, 0.5, -0.075, -0.025],
                             [0.4, 0.2, 0.0, 0.7, 0.05, 0.05, -0.5, 0.025, 0.075]])
    assert torch.allclose(feats, expected, atol=1e-6)


def test_pillar_net_shape_gradient_and_empty_cells():
    torch.manual_seed(0)
    rng = np.random.default_rng(2)
    net = PillarFeatureNet(grid=GRID, num_frames=3, out_channels=8, max_points_per_pillar=20)
    points, frame_index = pack_sweeps(_sweeps(rng))
    bev = net(points, frame_index, 2)
    assert bev.shape == (2, 3, 8, 32, 32)
    assert (bev >= 0).all()
    bev.sum().backward()
    assert net.linear.weight.grad is not None and net.linear.weight.grad.abs().sum() > 0
    # A batch where window 1 has no points at all keeps zeros there.
    only_first = frame_index < 3
    out = net(points[only_first], frame_index[only_first], 2)
    assert out[1].abs().sum() == 0 and out[0].abs().sum() > 0


def test_pillar_max_holds_the_relu_of_each_point_feature():
    # The encoder folds the ReLU into its max over a zero canvas; the result and the gradients must be those of
    # ReLU then max.
    torch.manual_seed(0)
    net = PillarFeatureNet(grid=GRID, num_frames=3, out_channels=8, max_points_per_pillar=20)
    points, frame_index = pack_sweeps(_sweeps(np.random.default_rng(5), batch=1))
    features, pillar, (h, w) = net.pillar_inputs(points, frame_index, 1)
    bev = net.encode(features, pillar, batch_size=1, height=h, width=w)
    activated = torch.relu(net.norm(net.linear(features)))
    canvas = torch.zeros(3 * h * w, 8)
    for p in torch.unique(pillar):  # the max per pillar, one at a time
        canvas[p] = activated[pillar == p].amax(dim=0)
    expected = canvas.view(1, 3, h, w, 8).permute(0, 1, 4, 2, 3)
    assert torch.allclose(bev, expected)
    weights = torch.randn(bev.shape)
    grad_folded = torch.autograd.grad((bev * weights).sum(), net.linear.weight)[0]
    grad_reference = torch.autograd.grad((expected * weights).sum(), net.linear.weight)[0]
    # point_linear sums the weight's gradient over the points in another order: float32 rounding of that sum.
    torch.testing.assert_close(grad_folded, grad_reference, rtol=1e-5, atol=1e-6 * float(grad_reference.abs().max()))


def test_pillar_max_hand_case():
    # Pillar 0: two points; pillar 1: one point below zero in channel 0; pillar 2: empty.
    features = torch.tensor([[1.0, -2.0], [3.0, -1.0], [-0.5, 4.0]], requires_grad=True)
    pillar = torch.tensor([0, 0, 1])
    out = pillar_max(features, pillar, num_pillars=3)
    assert out.tolist() == [[3.0, 0.0], [0.0, 4.0], [0.0, 0.0]]
    (out * torch.tensor([[10.0, 20.0], [30.0, 40.0], [50.0, 60.0]])).sum().backward()
    # Each output's gradient goes to its winner; outputs held at zero by the canvas give the points none.
    assert features.grad.tolist() == [[0.0, 0.0], [10.0, 0.0], [0.0, 40.0]]


def _scatter_amax(features, pillar, num_pillars):
    canvas = features.new_zeros(num_pillars, features.shape[1])
    return canvas.scatter_reduce(0, pillar[:, None].expand_as(features), features, reduce="amax", include_self=True)


@pytest.mark.parametrize("ties", [False, True])
def test_pillar_max_matches_torch_amax_value_and_gradient(ties):
    # With ties (a duplicated point, a feature exactly 0 against the zero canvas) torch shares the gradient evenly.
    torch.manual_seed(1)
    features = torch.randn(400, 6, dtype=torch.float64)
    pillar = torch.randint(0, 50, (400,))
    if ties:
        features[200:] = features[:200]
        pillar[200:] = pillar[:200]
        features[5, 2] = 0.0
    weights = torch.randn(60, 6, dtype=torch.float64)
    ours, reference = features.clone().requires_grad_(), features.clone().requires_grad_()
    out = pillar_max(ours, pillar, num_pillars=60)
    expected = _scatter_amax(reference, pillar, 60)
    assert torch.equal(out, expected)
    (out * weights).sum().backward()
    (expected * weights).sum().backward()
    assert torch.allclose(ours.grad, reference.grad)
    with torch.no_grad():
        assert torch.equal(pillar_max(features, pillar, num_pillars=60), expected)


def test_pillar_max_gradcheck_and_bad_input():
    torch.manual_seed(2)
    features = torch.randn(30, 3, dtype=torch.float64, requires_grad=True)
    pillar = torch.randint(0, 8, (30,))
    assert torch.autograd.gradcheck(lambda f: pillar_max(f, pillar, num_pillars=8), (features,))
    with pytest.raises(ValueError, match=r"\(M, C\) features.*\(30,\)"):
        pillar_max(features[:, 0], pillar, num_pillars=8)
    with pytest.raises(ValueError, match=r"\(29,\)"):
        pillar_max(features, pillar[:29], num_pillars=8)


@pytest.mark.parametrize("autocast,with_bias", [(False, False), (False, True), (True, False)])
def test_point_linear_matches_torch_linear_value_and_gradients(autocast, with_bias):
    torch.manual_seed(3)
    features, weight, bias = torch.randn(500, 9), torch.randn(8, 9), torch.randn(8) if with_bias else None
    grad_out = torch.randn(500, 8)
    results = []
    for fn in (point_linear, torch.nn.functional.linear):
        f, w = features.clone().requires_grad_(), weight.clone().requires_grad_()
        b = bias.clone().requires_grad_() if with_bias else None
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=autocast):
            out = fn(f, w, b)
        out.backward(grad_out.to(out.dtype))
        results.append((out, f.grad, w.grad) + ((b.grad,) if with_bias else ()))
    tolerance = dict(atol=0.1, rtol=0.02) if autocast else dict(atol=1e-4, rtol=1e-5)
    assert results[0][0].dtype == results[1][0].dtype == (torch.bfloat16 if autocast else torch.float32)
    for ours, reference in zip(*results):
        torch.testing.assert_close(ours.float(), reference.float(), **tolerance)
    with pytest.raises(ValueError, match=r"\(500, 9\).*\(8, 7\)"):
        point_linear(features, weight[:, :7])
    with pytest.raises(ValueError, match=r"\(8, 9\) and \(7,\)"):
        point_linear(features, weight, torch.zeros(7))


def test_pillar_net_invariant_to_point_order():
    torch.manual_seed(0)
    rng = np.random.default_rng(3)
    # 60 points in one pillar (more than max_points) plus scattered ones.
    dense = np.concatenate([rng.uniform(0.01, 0.24, (60, 2)), rng.uniform(-1, 1, (60, 1)), rng.uniform(0, 1, (60, 1))],
                           axis=1).astype(np.float32)
    windows = [[np.concatenate([dense, s]) for s in w] for w in _sweeps(rng, batch=1)]
    points, frame_index = pack_sweeps(windows)
    net = PillarFeatureNet(grid=GRID, num_frames=3, out_channels=8, max_points_per_pillar=20).eval()
    perm = torch.from_numpy(rng.permutation(len(points)))
    with torch.no_grad():
        # Equal up to float summation order of the pillar means.
        assert torch.allclose(net(points, frame_index, 1), net(points[perm], frame_index[perm], 1), atol=1e-5)


def test_pillar_net_keeps_at_most_max_points():
    net = PillarFeatureNet(grid=GRID, num_frames=3, out_channels=4, max_points_per_pillar=1).eval()
    with torch.no_grad():
        net.linear.weight.zero_()
        net.linear.weight[0, 2] = 1.0  # channel 0 = z (BN in eval with default stats is the identity)
    pts = torch.tensor([[0.1, 0.1, 1.0, 0.0], [0.1, 0.1, 1.5, 0.0]])
    bev = net(pts, torch.zeros(2, dtype=torch.long), 1)
    assert torch.isclose(bev.max(), torch.tensor(1.0)) or torch.isclose(bev.max(), torch.tensor(1.5))
    net.max_points_per_pillar = 20
    assert torch.isclose(net(pts, torch.zeros(2, dtype=torch.long), 1).max(), torch.tensor(1.5))


def test_pillar_net_bad_input():
    net = PillarFeatureNet(grid=GRID, num_frames=3, out_channels=4)
    pts = torch.zeros(4, 4)
    with pytest.raises(ValueError, match="non-finite.*row 2"):
        bad = pts.clone()
        bad[2, 1] = float("nan")
        net(bad, torch.zeros(4, dtype=torch.long), 1)
    with pytest.raises(ValueError, match="points must be"):
        net(torch.zeros(4, 3), torch.zeros(4, dtype=torch.long), 1)
    with pytest.raises(ValueError, match="frame_index must lie"):
        net(pts, torch.full((4,), 3), 1)
    with pytest.raises(ValueError, match="frame_index must be"):
        net(pts, torch.zeros(3, dtype=torch.long), 1)


def test_occupancy_hand_case():
    assert num_height_bins(GRID, 0.4) == 13
    enc = OccupancyEncoder(grid=GRID, num_frames=2, height_bin_size=0.4, ego_box=None)
    pts = torch.tensor([[0.1, 0.1, -3.0, 0.0], [0.1, 0.1, -2.7, 0.0], [-3.9, 3.9, 1.99, 0.0], [0.1, 0.1, 0.0, 0.0]])
    occ = enc(pts, torch.tensor([0, 0, 0, 1]), 1)
    assert occ.shape == (1, 2, 13, 32, 32)
    assert occ.sum() == 3  # the first two points share bin 0 of cell (16, 16)
    assert occ[0, 0, 0, 16, 16] == 1 and occ[0, 0, 12, 31, 0] == 1 and occ[0, 1, 7, 16, 16] == 1
