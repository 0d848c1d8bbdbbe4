"""Self-supervised and supervised losses: hand-computed values, gradients, perfect predictions, bad input."""

import numpy as np
import pytest
import torch

from selfsup_motion_ros.core.bev import GridConfig
from selfsup_motion_ros.model.builder import pillar_motionnet
from selfsup_motion_ros.model.config import LossConfig
from selfsup_motion_ros.model.inputs import Crop, pack_sweeps
from selfsup_motion_ros.model.losses import (
    SelfSupervisedLoss, SupervisedMotionLoss, chamfer_distance, gather_point_flow, ground_truth_cell_states,
    horizon_indices, pseudo_cell_states, rigidity_loss, smoothness_loss, state_loss, static_loss, still_points,
    supervised_motion_loss, temporal_consistency_loss,
)
from selfsup_motion_ros.model.neighbours import knn_indices, nearest_neighbours
from selfsup_motion_ros.labels.window import LabelledWindow
from selfsup_motion_ros.training.batches import collate_windows

GRID = GridConfig(x_range=(-4.0, 4.0), y_range=(-4.0, 4.0), z_range=(-3.0, 2.0), cell_size=0.25)
HORIZONS = (0.5, 1.0, -0.5)
VELOCITY = np.array([0.5, -0.25])  # box displacement per 0.5 s frame [m]


def _box_scene(rng, frame_offsets=(-2, -1, 0, 1, 2)):
    """A box of points translated by VELOCITY per frame over static ground points; frame t -> (points, dynamic)."""
    box = np.concatenate([rng.uniform(0.5, 2.0, (150, 2)), rng.uniform(-1.0, 0.5, (150, 1))], axis=1)
    ground = np.concatenate([rng.uniform(-3.9, -0.6, (200, 2)), np.full((200, 1), -1.6)], axis=1)
    frames = {}
    for t in frame_offsets:
        moved = box.copy()
        moved[:, :2] += VELOCITY * t
        pts = np.concatenate([moved, ground]).astype(np.float32)
        dyn = np.r_[np.ones(len(box), bool), np.zeros(len(ground), bool)]
        frames[t] = (pts, dyn)
    pieces = np.r_[np.zeros(len(box), np.int64), np.full(len(ground), -1)]
    return frames, pieces


def _window(frames, pieces):
    return LabelledWindow.from_steps(frames, pieces=pieces)


def _perfect_flow(batch):
    """(B, 3, 2, H, W) flow moving the box cells by VELOCITY * t and every other cell by 0."""
    flow = torch.zeros(batch.num_windows, 3, 2, GRID.height * GRID.width)
    box_cells = batch.cells[batch.dynamic]
    box_batch = batch.batch[batch.dynamic]
    for k, h in enumerate(HORIZONS):
        for c in range(2):
            flow[box_batch, k, c, box_cells] = float(VELOCITY[c] * h / 0.5)
    return flow.reshape(batch.num_windows, 3, 2, GRID.height, GRID.width)


def test_gather_point_flow_hand_case():
    flow = torch.zeros(2, 1, 2, 2, 3)
    flow[1, 0, 0, 1, 2] = 7.0  # window 1, x displacement of row 1 col 2 (linear cell 5)
    flow[0, 0, 1, 0, 1] = -3.0  # window 0, y of linear cell 1
    out = gather_point_flow(flow, batch=torch.tensor([1, 0, 0]), cells=torch.tensor([5, 1, 5]))
    assert out.shape == (1, 3, 2)
    assert out[0].tolist() == [[7.0, 0.0], [0.0, -3.0], [0.0, 0.0]]
    with pytest.raises(ValueError, match="cells must lie"):
        gather_point_flow(flow, batch=torch.tensor([0]), cells=torch.tensor([6]))
    with pytest.raises(ValueError, match=r"\(B, K, 2, H, W\)"):
        gather_point_flow(flow[:, :, :1], batch=torch.tensor([0]), cells=torch.tensor([0]))


def test_chamfer_symmetric_hand_case():
    src = torch.tensor([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    tgt = torch.tensor([[0.0, 0.0, 0.5]])
    # forward: 0.25 and 1.25 (mean 0.75); backward: 0.25.
    assert torch.isclose(chamfer_distance(src, tgt), torch.tensor(1.0))
    assert torch.isclose(chamfer_distance(src, tgt, reduction="sum"), torch.tensor(1.75))


def test_chamfer_forward_l1_hand_case():
    src = torch.tensor([[1.0, 1.0, 5.0]])  # z is set to 0
    tgt = torch.tensor([[0.0, 0.0, 1.0], [3.0, 1.0, 0.0]])
    assert torch.isclose(chamfer_distance(src, tgt, form="forward_l1"), torch.tensor(2.0))


def test_chamfer_gradient_matches_dense_autograd():
    gen = torch.Generator().manual_seed(0)
    src = torch.randn(40, 3, generator=gen, dtype=torch.float64, requires_grad=True)
    tgt = torch.randn(55, 3, generator=gen, dtype=torch.float64, requires_grad=True)
    loss = chamfer_distance(src, tgt)
    loss.backward()
    grads = src.grad.clone(), tgt.grad.clone()
    src.grad, tgt.grad = None, None
    d = torch.cdist(src, tgt) ** 2
    dense = d.min(dim=1).values.mean() + d.min(dim=0).values.mean()
    dense.backward()
    assert torch.allclose(loss, dense)
    assert torch.allclose(grads[0], src.grad) and torch.allclose(grads[1], tgt.grad)


def test_chamfer_windows_are_separate():
    gen = torch.Generator().manual_seed(1)
    a_s, a_t = torch.randn(10, 3, generator=gen), torch.randn(12, 3, generator=gen)
    b_s, b_t = torch.randn(7, 3, generator=gen) + 50, torch.randn(9, 3, generator=gen) + 50
    joint = chamfer_distance(torch.cat([a_s, b_s]), torch.cat([b_t, a_t]),
                             source_batch=torch.tensor([0] * 10 + [1] * 7),
                             target_batch=torch.tensor([1] * 9 + [0] * 12))
    separate = (chamfer_distance(a_s, a_t) + chamfer_distance(b_s, b_t)) / 2
    assert torch.isclose(joint, separate)
    # A window without targets is skipped, not matched elsewhere.
    only_a = chamfer_distance(torch.cat([a_s, b_s]), a_t, source_batch=torch.tensor([0] * 10 + [1] * 7),
                              target_batch=torch.zeros(12, dtype=torch.long), num_windows=2)
    assert torch.isclose(only_a, chamfer_distance(a_s, a_t))


def test_knn_indices_per_window_and_missing():
    ref = torch.tensor([[0.0, 0.0], [10.0, 0.0], [1.0, 0.0]])
    q = torch.tensor([[9.0, 0.0], [0.2, 0.0]])
    idx = knn_indices(q, ref, k=2, query_batch=torch.tensor([0, 1]), reference_batch=torch.tensor([0, 0, 1]))
    assert idx.tolist() == [[1, 0], [2, -1]]
    near, found = nearest_neighbours(q, ref[:2], query_batch=torch.tensor([0, 1]), reference_batch=torch.tensor([0, 0]))
    assert found.tolist() == [True, False] and near[0].tolist() == [10.0, 0.0]


@pytest.mark.parametrize("p", [1.0, 2.0])
def test_knn_indices_match_a_brute_force_search_window_by_window(p):
    # Windows overlap in space (one shares window 0's coordinates exactly), one has fewer references than k and
    # one none: each query must get its own window's nearest references, in order, then -1.
    gen = torch.Generator().manual_seed(3)
    ref = torch.cat([torch.rand(40, 3, generator=gen) * 60 - 30, torch.rand(40, 3, generator=gen) * 60 - 30,
                     torch.rand(2, 3, generator=gen) * 5 + 200])
    ref_batch = torch.tensor([0] * 40 + [2] * 40 + [3] * 2)
    ref[40:80] = ref[:40]  # window 2 holds window 0's points
    query = torch.rand(30, 3, generator=gen) * 80 - 40
    query_batch = torch.tensor([0, 1, 2, 3] * 7 + [0, 2])
    idx = knn_indices(query, ref, k=3, p=p, query_batch=query_batch, reference_batch=ref_batch)
    for row in range(len(query)):
        own = torch.nonzero(ref_batch == query_batch[row]).flatten()
        dist = torch.cdist(query[row:row + 1].double(), ref[own].double(), p=p)[0]
        expected = own[torch.argsort(dist)][:3].tolist()
        assert idx[row].tolist() == expected + [-1] * (3 - len(expected))


def test_static_loss_hand_case():
    flows = torch.tensor([[[1.0, -1.0], [0.0, 2.0], [5.0, 5.0]]])
    static = torch.tensor([True, True, False])
    assert torch.isclose(static_loss(flows, static=static, batch=torch.zeros(3, dtype=torch.long), num_windows=1),
                         torch.tensor(2.0))


def test_rigidity_loss_hand_case():
    flows = torch.tensor([[[0.0, 0.0], [2.0, 0.0], [9.0, 9.0], [4.0, 4.0]]])
    pieces = torch.tensor([0, 0, 1, -1])
    loss = rigidity_loss(flows, pieces=pieces, batch=torch.zeros(4, dtype=torch.long), num_windows=1)
    assert torch.isclose(loss, torch.tensor(0.5))  # piece 0: deviation 1 each; piece 1: 0
    # Same piece id in two windows is two pieces.
    loss2 = rigidity_loss(flows[:, :2], pieces=torch.tensor([0, 0]), batch=torch.tensor([0, 1]), num_windows=2)
    assert loss2 == 0


def test_temporal_consistency_hand_case():
    batch = torch.zeros(2, dtype=torch.long)
    consistent = torch.tensor([[[1.0, 0.0]], [[2.0, 0.0]], [[-1.0, 0.0]]]).expand(3, 2, 2)
    assert temporal_consistency_loss(consistent, frames=(1, 2, -1), batch=batch, num_windows=1) == 0
    flows = torch.tensor([[[1.0, 0.0]], [[4.0, 0.0]], [[0.0, 0.0]]])
    # per step: (1,0), (2,0), (0,0); mean (1,0); deviations 0, 1, 1 -> 2/3
    loss = temporal_consistency_loss(flows, frames=(1, 2, -1), batch=batch[:1], num_windows=1)
    assert torch.isclose(loss, torch.tensor(2.0 / 3.0))


def test_smoothness_hand_case():
    points = torch.tensor([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    flows = torch.tensor([[[0.0, 0.0], [1.0, 1.0]]])
    loss = smoothness_loss(points, flows, batch=torch.zeros(2, dtype=torch.long), num_windows=1, k=1)
    assert torch.isclose(loss, torch.tensor(2.0))


def test_every_loss_zero_for_perfect_prediction():
    rng = np.random.default_rng(0)
    windows = [_window(*_box_scene(rng)) for _ in range(2)]
    batch = collate_windows(windows, frames=(1, 2, -1), grid=GRID)
    flow = _perfect_flow(batch)
    cfg = LossConfig(chamfer_form="symmetric_squared", smooth_weight=0.0)
    terms = SelfSupervisedLoss(cfg, horizons_s=HORIZONS)(flow, batch)
    assert set(terms) == {"chamfer", "static", "rigidity", "temporal", "total"}
    for name, value in terms.items():
        assert float(value) < 1e-9, name
    plain = SelfSupervisedLoss(LossConfig(chamfer_form="symmetric_squared", masked_chamfer=False),
                               horizons_s=HORIZONS)(flow, batch)
    assert "static" not in plain and float(plain["chamfer"]) < 1e-9
    l1 = SelfSupervisedLoss(LossConfig(chamfer_form="forward_l1"), horizons_s=HORIZONS)(flow, batch)
    assert float(l1["chamfer"]) > 0  # the code's form compares z = 0 predictions with real heights
    assert float(SelfSupervisedLoss(cfg, horizons_s=HORIZONS)(torch.zeros_like(flow), batch)["total"]) > 0.1


def test_total_is_weighted_sum_and_switches():
    rng = np.random.default_rng(1)
    batch = collate_windows([_window(*_box_scene(rng))], frames=(1, 2, -1), grid=GRID)
    torch.manual_seed(0)
    flow = torch.randn(1, 3, 2, GRID.height, GRID.width, requires_grad=True)
    cfg = LossConfig(smooth_weight=0.3)
    terms = SelfSupervisedLoss(cfg, horizons_s=HORIZONS)(flow, batch)
    expected = terms["chamfer"] + terms["static"] + 0.1 * terms["rigidity"] + 0.4 * terms["temporal"] \
        + 0.3 * terms["smooth"]
    assert torch.isclose(terms["total"], expected)
    terms["total"].backward()
    assert flow.grad is not None and flow.grad.abs().sum() > 0
    off = SelfSupervisedLoss(LossConfig(rigidity_weight=0, temporal_weight=0), horizons_s=HORIZONS)(flow, batch)
    assert set(off) == {"chamfer", "static", "total"}
    one = SelfSupervisedLoss(LossConfig(frames=(1,)), horizons_s=(0.5,))(flow[:, :1], batch)
    assert one["temporal"].item() == 0


def test_bad_input_raises():
    rng = np.random.default_rng(2)
    frames, pieces = _box_scene(rng)
    bad = {t: (p.copy(), d) for t, (p, d) in frames.items()}
    bad[1][0][3, 2] = np.nan
    with pytest.raises(ValueError, match="frame 1: points hold NaN"):
        collate_windows([_window(bad, pieces)], frames=(1, 2, -1), grid=GRID)
    with pytest.raises(ValueError, match=r"lacks loss frames \[-1\]"):
        collate_windows([_window({t: frames[t] for t in (0, 1, 2)}, pieces)], frames=(1, 2, -1), grid=GRID)
    with pytest.raises(ValueError, match="pieces .* do not match frame 0"):
        collate_windows([_window(frames, pieces[:-1])], frames=(1, 2, -1), grid=GRID)
    with pytest.raises(ValueError, match="not a model horizon"):
        horizon_indices((1, 2, -1), frame_interval_s=0.5, horizons_s=(0.5, 1.0))
    with pytest.raises(ValueError, match="source and target"):
        chamfer_distance(torch.zeros(3, 2), torch.zeros(3, 3))
    with pytest.raises(ValueError, match=r"flows must be \(K, 3, 2\)"):
        static_loss(torch.zeros(1, 3, 3), static=torch.ones(3, dtype=torch.bool),
                    batch=torch.zeros(3, dtype=torch.long), num_windows=1)
    with pytest.raises(ValueError, match="loss.chamfer_form"):
        LossConfig(chamfer_form="l2")


def test_supervised_loss_hand_case():
    pred = torch.zeros(1, 1, 2, 1, 2, requires_grad=True)
    target = torch.tensor([[[[[0.5, 3.0]], [[0.0, float("nan")]]]]])
    valid = torch.tensor([[[True, False]]])
    # cell 0: smooth L1 of (0.5, 0) = (0.125, 0) -> mean 0.0625; cell 1 invalid.
    loss = supervised_motion_loss(pred, target, valid=valid)
    assert torch.isclose(loss, torch.tensor(0.0625))
    loss.backward()
    assert torch.isfinite(pred.grad).all()
    assert torch.isclose(SupervisedMotionLoss(kind="l1")(pred, target, valid=valid), torch.tensor(0.25))
    assert supervised_motion_loss(target.nan_to_num(), target.nan_to_num(), valid=valid) == 0
    with pytest.raises(ValueError, match="valid must be"):
        supervised_motion_loss(pred, target, valid=valid[0])


def test_optimisation_reduces_loss_on_translated_box():
    torch.manual_seed(0)
    rng = np.random.default_rng(3)
    frames, pieces = _box_scene(rng)
    batch = collate_windows([_window(frames, pieces)], frames=(1, 2, -1), grid=GRID)
    sweeps = [np.c_[frames[t][0], np.full(len(frames[t][0]), 0.5, np.float32)] for t in (-2, -1, 0)]
    points, frame_index = pack_sweeps([sweeps])
    model = pillar_motionnet(grid=GRID, pillar_channels=8, width_mult=0.25, horizons_s=HORIZONS, ego_box=None)
    loss_fn = SelfSupervisedLoss(LossConfig(), horizons_s=HORIZONS)
    optimiser = torch.optim.AdamW(model.parameters(), lr=0.01, weight_decay=0.01)
    losses = []
    for _ in range(12):
        total = loss_fn(model(points, frame_index, 1), batch)["total"]
        optimiser.zero_grad()
        total.backward()
        optimiser.step()
        losses.append(total.item())
    assert losses[-1] < 0.7 * losses[0], losses


def test_collate_crops_and_keeps_labels_aligned():
    pts = np.array([[0.1, 0.1, 0.0], [3.0, 3.0, 0.0], [9.0, 0.0, 0.0], [1.0, 0.0, 0.0]], np.float32)
    dyn = np.array([True, False, True, False])
    window = LabelledWindow.from_steps({0: (pts, dyn), 1: (pts, dyn)}, pieces=np.array([4, 5, 6, 7]))
    batch = collate_windows([window, window], frames=(1,), grid=GRID, ego_box=(-0.5, 0.5, -0.5, 0.5))
    # Row 0 is on the ego box, row 2 outside the 8 m grid.
    assert batch.points.shape == (4, 3) and batch.batch.tolist() == [0, 0, 1, 1]
    assert batch.pieces.tolist() == [5, 7, 5, 7] and batch.dynamic.tolist() == [False, False, False, False]
    assert batch.cells.tolist() == [28 * 32 + 28, 16 * 32 + 20] * 2
    assert batch.targets[1].points.shape == (4, 3)


@pytest.mark.parametrize("crop_targets", [False, True])
def test_collate_on_a_crop_keeps_the_crops_points_with_crop_cells(crop_targets):
    # GRID is 32 x 32 cells of 0.25 m from (-4, -4); window 0's 16-cell crop starts at (row 16, col 0): y >= 0,
    # x < 0; window 1's at (row 0, col 16): y < 0, x >= 0.
    pts = np.array([[-3.0, 1.0, 0.0], [3.0, -1.0, 0.0], [-1.0, -1.0, 0.0], [2.0, -3.9, 0.0]], np.float32)
    dyn = np.array([True, False, True, False])
    window = LabelledWindow.from_steps({0: (pts, dyn), 1: (pts + 0.1, dyn)}, pieces=np.array([4, 5, 6, 7]))
    crop = Crop(torch.tensor([[16, 0], [0, 16]]), 16)
    batch = collate_windows([window, window], frames=(1,), grid=GRID, crop=crop, crop_targets=crop_targets)
    assert batch.batch.tolist() == [0, 1, 1] and batch.pieces.tolist() == [4, 5, 7]
    assert batch.dynamic.tolist() == [True, False, False]
    # Crop cells (row - origin row) * 16 + (col - origin col): (-3, 1) is cell (20, 4) of the grid -> (4, 4);
    # (3, -1) is (12, 28) -> (12, 12); (2, -3.9) is (0, 24) -> (0, 8).
    assert batch.cells.tolist() == [4 * 16 + 4, 12 * 16 + 12, 0 * 16 + 8]
    target = batch.targets[1]
    assert target.batch.tolist() == ([0, 1, 1] if crop_targets else [0, 0, 0, 0, 1, 1, 1, 1])
    with pytest.raises(ValueError, match="3 origins for 2 samples"):
        collate_windows([window, window], frames=(1,), grid=GRID, crop=Crop(torch.zeros(3, 2, dtype=torch.long), 16))


def test_chamfer_clipping_caps_far_pairs_and_their_gradient():
    src = torch.tensor([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0]], requires_grad=True)
    tgt = torch.tensor([[0.5, 0.0, 0.0]])
    # Hand-computed, symmetric squared, mean per direction: forward (0.25 + min(9.5^2, 4)) / 2, backward 0.25.
    loss = chamfer_distance(src, tgt, max_distance=2.0)
    assert torch.isclose(loss, torch.tensor((0.25 + 4.0) / 2 + 0.25))
    loss.backward()
    assert src.grad[1].abs().sum() == 0 and src.grad[0, 0] < 0  # the far point gets no pull, the near one does
    l1 = chamfer_distance(src.detach(), tgt, form="forward_l1", max_distance=2.0)
    assert torch.isclose(l1, torch.tensor((0.5 + 2.0) / 2))
    with pytest.raises(ValueError, match="max_distance"):
        chamfer_distance(src, tgt, max_distance=-1.0)


@pytest.mark.parametrize("form", ["symmetric_squared", "forward_l1"])
def test_clipped_chamfer_equals_dense_clipped_minimum(form):
    # The search stops at the clip distance; the loss and its gradient must still be those of clipping every
    # nearest-neighbour distance of a dense search. Two windows, one source window without targets, most pairs
    # beyond the 1 m clip.
    gen = torch.Generator().manual_seed(4)
    src = (torch.rand(60, 3, generator=gen, dtype=torch.float64) * 8).requires_grad_(True)
    tgt = (torch.rand(50, 3, generator=gen, dtype=torch.float64) * 8).requires_grad_(True)
    src_batch, tgt_batch = torch.tensor([0] * 30 + [1] * 20 + [2] * 10), torch.tensor([0] * 25 + [1] * 25)
    loss = chamfer_distance(src, tgt, source_batch=src_batch, target_batch=tgt_batch, num_windows=3, form=form,
                            max_distance=1.0)
    loss.backward()
    grads = src.grad.clone(), tgt.grad.clone()
    src.grad, tgt.grad = None, None
    per_window = []
    for b in (0, 1):
        s, t = src[src_batch == b], tgt[tgt_batch == b]
        if form == "forward_l1":
            flat = torch.cat([s[:, :2], torch.zeros_like(s[:, :1])], dim=1)
            per_window.append(torch.cdist(flat, t, p=1).min(dim=1).values.clamp(max=1.0).mean())
        else:
            d = (torch.cdist(s, t) ** 2).clamp(max=1.0)
            per_window.append(d.min(dim=1).values.mean() + d.min(dim=0).values.mean())
    dense = torch.stack(per_window).mean()
    dense.backward()
    assert torch.allclose(loss, dense)
    assert torch.allclose(grads[0], src.grad) and torch.allclose(grads[1], tgt.grad)
    assert (grads[0][50:] == 0).all()  # the window without targets takes no part


def test_knn_indices_stop_at_max_distance():
    ref = torch.tensor([[0.0, 0.0], [3.0, 0.0]])
    q = torch.tensor([[0.5, 0.0], [1.8, 0.0]])
    idx = knn_indices(q, ref, k=2, max_distance=1.5)
    assert idx.tolist() == [[0, -1], [1, -1]]


def test_pseudo_cell_states_hand_case():
    # window 0: cell 1 has 2 of 5 points dynamic (0.4: moving), cell 2 has 1 of 3 (still); window 1: cell 1 all static
    cells = torch.tensor([1, 1, 1, 1, 1, 2, 2, 2, 1])
    batch = torch.tensor([0, 0, 0, 0, 0, 0, 0, 0, 1])
    dynamic = torch.tensor([1, 1, 0, 0, 0, 1, 0, 0, 0], dtype=torch.bool)
    states = pseudo_cell_states(dynamic=dynamic, batch=batch, cells=cells, num_windows=2, num_cells=4)
    assert states.tolist() == [[-1, 1, 0, -1], [-1, 0, -1, -1]]
    strict = pseudo_cell_states(dynamic=dynamic, batch=batch, cells=cells, num_windows=2, num_cells=4,
                                dynamic_fraction=0.5)
    assert strict[0, 1] == 0
    with pytest.raises(ValueError, match="dynamic_fraction"):
        pseudo_cell_states(dynamic=dynamic, batch=batch, cells=cells, num_windows=2, num_cells=4, dynamic_fraction=0)
    with pytest.raises(ValueError, match=r"must all be \(N,\)"):
        pseudo_cell_states(dynamic=dynamic[:-1], batch=batch, cells=cells, num_windows=2, num_cells=4)


def test_state_loss_is_balanced_over_classes_and_has_gradient():
    logit = torch.tensor([[[0.0, 2.0, -1.0, 5.0]]], requires_grad=True)
    states = torch.tensor([[[1, 0, 0, -1]]], dtype=torch.int8)
    loss = state_loss(logit, states)
    moving = np.log(2.0)  # BCE of logit 0 against 1
    still = (np.log1p(np.exp(2.0)) + np.log1p(np.exp(-1.0))) / 2
    assert loss.item() == pytest.approx((moving + still) / 2, rel=1e-6)
    loss.backward()
    assert logit.grad[0, 0, 3] == 0 and logit.grad[0, 0, 0] < 0 and logit.grad[0, 0, 1] > 0
    assert state_loss(logit, torch.full_like(states, -1)).item() == 0
    with pytest.raises(ValueError, match=r"both be \(B, H, W\)"):
        state_loss(logit[0], states[0])


def test_ground_truth_cell_states_follow_motionnets_static_rule():
    target = torch.zeros(1, 2, 2, 1, 3)
    target[0, 1, 0, 0, 1] = 0.02   # moves 2 cm at the second horizon only
    target[0, 0, 1, 0, 2] = 0.005  # under 1 cm: still
    valid = torch.tensor([[[True, True, False]]])
    assert ground_truth_cell_states(target, valid).tolist() == [[[0, 1, -1]]]


def test_state_term_joins_the_total_only_with_its_logit():
    rng = np.random.default_rng(4)
    batch = collate_windows([_window(*_box_scene(rng))], frames=(1, 2, -1), grid=GRID)
    flow = _perfect_flow(batch)
    loss = SelfSupervisedLoss(LossConfig(state_weight=0.5), horizons_s=HORIZONS)
    with pytest.raises(ValueError, match="needs the motion-state head's logit"):
        loss(flow, batch)
    states = pseudo_cell_states(dynamic=batch.dynamic, batch=batch.batch, cells=batch.cells, num_windows=1,
                                num_cells=GRID.height * GRID.width).reshape(1, GRID.height, GRID.width)
    right = torch.where(states == 1, 20.0, -20.0)  # a confident, correct state head: term near 0
    terms = loss(flow, batch, state_logit=right)
    assert terms["state"].item() < 1e-6
    wrong = loss(flow, batch, state_logit=-right)
    assert wrong["state"].item() > 10
    assert torch.isclose(wrong["total"], terms["total"] + 0.5 * (wrong["state"] - terms["state"]))


def test_state_labels_need_a_registration_when_asked_and_still_clusters_are_static():
    """Frame-0 points: a car registered moving, a false-dynamic wall registered still, a bush with no registration."""
    cells = torch.tensor([0, 0, 1, 1, 2, 2])
    batch = torch.zeros(6, dtype=torch.long)
    dynamic = torch.ones(6, dtype=torch.bool)
    nan = float("nan")
    registered = torch.tensor([[1.0, 0.0], [1.0, 0.0], [0.05, 0.0], [0.0, 0.05], [nan, nan], [nan, nan]])
    moving = dynamic & ~still_points(registered, frame_interval_s=0.5, still_mps=0.5)
    assert moving.tolist() == [True, True, False, False, True, True]
    known = ~moving | torch.isfinite(registered).all(dim=1)
    states = pseudo_cell_states(dynamic=moving, batch=batch, cells=cells, num_windows=1, num_cells=4, known=known)
    assert states.tolist() == [[1, 0, -1, -1]]  # the unregistered bush: no label rather than "moving"
    assert still_points(registered, frame_interval_s=0.5, still_mps=0.0).sum() == 0  # 0 = off
    with pytest.raises(ValueError, match=r"registered must be \(N, 2\)"):
        still_points(registered[:, :1], frame_interval_s=0.5, still_mps=0.5)
