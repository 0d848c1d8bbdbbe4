"""MotionNet evaluation protocol on a hand-built 20 x 20 frame (border 8 leaves rows/cols 8..11)."""

import numpy as np
import pytest
import torch

from selfsup_motion_ros.model.metrics import (
    MotionMetrics, evaluated_cells, flow_at_horizon, frame_errors, motion_groups,
)

GT_H = (0.5, 1.0)


def _frame():
    """pred (2, 2, H, W) at GT_H, gt (2, 2, H, W), occupied, valid; cells listed with their 1 s error."""
    shape = (20, 20)
    gt = np.zeros((2, 2, *shape))
    pred = np.zeros((2, 2, *shape))
    occupied = np.zeros(shape, bool)
    valid = np.ones(shape, bool)

    def cell(r, c, gt_1s, pred_1s, gt_05=None):
        gt[1, :, r, c] = gt_1s
        gt[0, :, r, c] = np.asarray(gt_1s) / 2 if gt_05 is None else gt_05
        pred[1, :, r, c] = pred_1s
        pred[0, :, r, c] = gt[0, :, r, c]
        occupied[r, c] = True

    cell(8, 8, (0, 0), (0.3, 0.4))        # static, error 0.5
    cell(8, 9, (0, 0), (0, 0))            # static, error 0
    cell(8, 10, (0, 0), (0, 1))           # static, error 1
    cell(9, 8, (3, 0), (3, 2))            # slow, error 2
    cell(9, 9, (0, 4), (0, 4))            # slow, error 0
    cell(11, 8, (0.05, 0), (0, 0), gt_05=(0.05, 0))  # slow (all_steps) / static (paper_code), error 0.05
    cell(10, 10, (6, 8), (9, 12))         # fast, error 5
    cell(10, 11, (0, -12), (0, -12))      # fast, error 0
    cell(11, 11, (0, 25), (0, 0))         # >= 20 m: in no group
    cell(2, 2, (0, 0), (100, 0))          # border: excluded
    cell(9, 11, (0, 0), (7, 0))           # invalid: excluded
    valid[9, 11] = False
    gt[1, :, 9, 10] = (1, 0)              # slow but empty: excluded
    pred[1, :, 9, 10] = (9, 9)
    return pred, gt, occupied, valid


def test_evaluated_cells_border_and_masks():
    _, _, occupied, valid = _frame()
    cells = evaluated_cells(occupied, valid)
    assert cells.sum() == 9 and not cells[2, 2] and not cells[9, 11] and not cells[9, 10]
    with pytest.raises(ValueError, match="border"):
        evaluated_cells(occupied, valid, border=10)


def test_groups_hand_case_both_static_rules():
    pred, gt, occupied, valid = _frame()
    errors = frame_errors(pred=pred, pred_horizons_s=GT_H, gt=gt, gt_horizons_s=GT_H, occupied=occupied, valid=valid)
    assert sorted(errors[("static", 1.0)].round(6)) == [0, 0.5, 1]
    assert sorted(errors[("slow", 1.0)].round(6)) == [0, 0.05, 2]
    assert sorted(errors[("fast", 1.0)].round(6)) == [0, 5]
    assert all(len(errors[(g, 0.5)]) == len(errors[(g, 1.0)]) and not errors[(g, 0.5)].any()
               for g in ("static", "slow", "fast"))
    paper = frame_errors(pred=pred, pred_horizons_s=GT_H, gt=gt, gt_horizons_s=GT_H, occupied=occupied, valid=valid,
                         static_rule="paper_code")
    assert sorted(paper[("static", 1.0)].round(6)) == [0, 0.05, 0.5, 1]
    assert sorted(paper[("slow", 1.0)].round(6)) == [0, 2]


def test_accumulator_means_medians_concatenate_frames():
    pred, gt, occupied, valid = _frame()
    metrics = MotionMetrics()
    metrics.update(pred=pred, pred_horizons_s=GT_H, gt=gt, gt_horizons_s=GT_H, occupied=occupied, valid=valid)
    first = metrics.compute()
    assert first["static/mean_1.0s"] == pytest.approx(0.5) and first["static/median_1.0s"] == pytest.approx(0.5)
    assert first["slow/mean_1.0s"] == pytest.approx(2.05 / 3) and first["slow/median_1.0s"] == pytest.approx(0.05)
    assert first["fast/mean_1.0s"] == pytest.approx(2.5) and first["fast/median_1.0s"] == pytest.approx(2.5)
    assert first["static/cells"] == 3 and first["frames"] == 1
    # Second frame: only one static cell, error 2 -> errors are pooled over cells, not averaged per frame.
    pred2, gt2 = np.zeros_like(pred), np.zeros_like(gt)
    occ2 = np.zeros_like(occupied)
    occ2[10, 10] = True
    pred2[1, :, 10, 10] = (0, 2)
    metrics.update(pred=torch.from_numpy(pred2), pred_horizons_s=GT_H, gt=gt2, gt_horizons_s=GT_H, occupied=occ2,
                   valid=valid)
    both = metrics.compute()
    assert both["static/mean_1.0s"] == pytest.approx(3.5 / 4) and both["static/median_1.0s"] == pytest.approx(0.75)
    assert both["fast/mean_1.0s"] == pytest.approx(2.5)


def test_empty_group_is_nan():
    pred, gt, occupied, valid = _frame()
    metrics = MotionMetrics()
    metrics.update(pred=pred, pred_horizons_s=GT_H, gt=gt, gt_horizons_s=GT_H, occupied=np.zeros_like(occupied),
                   valid=valid)
    out = metrics.compute()
    assert np.isnan(out["fast/mean_1.0s"]) and out["fast/cells"] == 0


def test_flow_at_horizon_extrapolates_linearly():
    flow = np.arange(2 * 2 * 3 * 3, dtype=float).reshape(2, 2, 3, 3)
    assert np.array_equal(flow_at_horizon(flow, (0.5, -0.5), 0.5), flow[0])
    assert np.array_equal(flow_at_horizon(flow, (0.5, -0.5), 1.0), 2 * flow[0])
    assert np.array_equal(flow_at_horizon(flow[1:], (-0.5,), -1.0), 2 * flow[1])
    with pytest.raises(ValueError, match="extrapolate"):
        flow_at_horizon(flow[1:], (-0.5,), 1.0)


def test_half_second_model_evaluated_at_one_second():
    pred, gt, occupied, valid = _frame()
    only_half = pred[1:] / 2  # a +0.5 s prediction that extrapolates to the same 1 s flow
    errors = frame_errors(pred=only_half, pred_horizons_s=(0.5,), gt=gt, gt_horizons_s=GT_H, occupied=occupied,
                          valid=valid, horizons_s=(1.0,))
    assert sorted(errors[("fast", 1.0)].round(6)) == [0, 5]


def test_bad_input_raises():
    pred, gt, occupied, valid = _frame()
    with pytest.raises(ValueError, match="gt must be"):
        frame_errors(pred=pred, pred_horizons_s=GT_H, gt=gt[:1], gt_horizons_s=GT_H, occupied=occupied, valid=valid)
    with pytest.raises(ValueError, match="1.0 s horizon"):
        motion_groups(gt[:1], (0.5,))
    with pytest.raises(ValueError, match="share"):
        frame_errors(pred=pred[..., :10], pred_horizons_s=GT_H, gt=gt, gt_horizons_s=GT_H, occupied=occupied,
                     valid=valid)
    with pytest.raises(ValueError, match="static_rule"):
        MotionMetrics(static_rule="median")


def test_paired_bootstrap_calls_a_change_only_when_its_interval_excludes_zero():
    from selfsup_motion_ros.model.metrics import compare_verdict, paired_bootstrap

    rng = np.random.default_rng(0)
    a = rng.uniform(1.0, 3.0, 40)
    mean, low, high, n = paired_bootstrap(a, a - 0.5)  # every frame 0.5 m better: hand-computed difference
    assert n == 40 and mean == pytest.approx(-0.5) and low == pytest.approx(-0.5) and high == pytest.approx(-0.5)
    assert compare_verdict(a, a - 0.5)[0] == "better" and compare_verdict(a, a + 0.5)[0] == "worse"
    noise = a + rng.normal(0.0, 0.3, 40) - 0.001  # a 1 mm shift drowned in per-frame noise
    assert compare_verdict(a, noise)[0] == "no significant change"
    with_nan = a.copy()
    with_nan[:5] = np.nan
    assert paired_bootstrap(with_nan, a)[3] == 35
    assert np.isnan(paired_bootstrap(a[:1], a[:1])[0])
    with pytest.raises(ValueError, match="paired"):
        paired_bootstrap(a, a[:3])
