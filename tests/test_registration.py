"""Cluster registration (model.registration) and its loss term: hand-made scenes with known motion, a long object
that a one-directional match lets slide, ambiguity and small clusters left unlabelled, bad input, the loss's value
and gradient. Augmentation and the trainer's cache: tests/test_training_data.py."""


import numpy as np
import pytest
import torch

from selfsup_motion_ros.model.config import LossConfig
from selfsup_motion_ros.model.config import RegistrationConfig
from selfsup_motion_ros.model.losses import registration_loss
from selfsup_motion_ros.model.registration import register_clusters
from selfsup_motion_ros.labels.window import LabelledWindow
from selfsup_motion_ros.training.batches import collate_windows

FRAMES = (-1, 1, 2)


def _outline(length: float, width: float, spacing: float = 0.1) -> np.ndarray:
    """(N, 3) points on the four sides of a length x width rectangle centred at the origin."""
    xs = np.arange(-length / 2, length / 2 + 1e-9, spacing)
    ys = np.arange(-width / 2, width / 2 + 1e-9, spacing)
    sides = [np.c_[xs, np.full_like(xs, -width / 2)], np.c_[xs, np.full_like(xs, width / 2)],
             np.c_[np.full_like(ys, -length / 2), ys], np.c_[np.full_like(ys, length / 2), ys]]
    flat = np.concatenate(sides)
    return np.c_[flat, np.zeros(len(flat))]


def _scene(objects, *, ground: int = 300, seed: int = 0):
    """Frames -1..2 of objects [(points (N, 3) at frame 0, one-step displacement (2,))] over static ground points:
    frame t -> ((M, 3) points, (M,) dynamic)."""
    rng = np.random.default_rng(seed)
    static = np.c_[rng.uniform(-20, 20, (ground, 2)), np.full(ground, -1.5)]
    frames = {}
    for t in (0, *FRAMES):
        moved = [pts + np.r_[t * np.asarray(step, float), 0.0] for pts, step in objects]
        points = np.concatenate(moved + [static]).astype(np.float32)
        dynamic = np.r_[np.ones(sum(len(m) for m in moved), bool), np.zeros(ground, bool)]
        frames[t] = (points, dynamic)
    return frames


def _register(frames, **settings):
    points, dynamic = frames[0]
    return register_clusters(points, dynamic, {t: frames[t] for t in FRAMES}, frame_interval_s=0.5,
                             config=RegistrationConfig(**settings))


def test_car_moving_farther_than_the_chamfer_clip_is_registered():
    car = _outline(4.5, 1.8) + np.r_[3.0, 5.0, 0.0]
    frames = _scene([(car, (4.0, -1.0))])
    steps = _register(frames)
    dynamic = frames[0][1]
    assert np.isnan(steps[~dynamic]).all()  # static points get no label
    np.testing.assert_allclose(steps[dynamic], np.tile([4.0, -1.0], (dynamic.sum(), 1)), atol=0.15)


def test_static_points_far_from_every_dynamic_one_are_left_out():
    # the search image covers the dynamic points and their reach only; a static point beyond it is no index error
    car = _outline(4.5, 1.8) + np.r_[3.0, 5.0, 0.0]
    frames = _scene([(car, (4.0, -1.0))], ground=50)
    far = np.array([[300.0, 2.0, -1.5], [2.0, 300.0, -1.5]], np.float32)
    points, dynamic = frames[0]
    steps = register_clusters(np.r_[points, far], np.r_[dynamic, False, False], {t: frames[t] for t in FRAMES},
                              frame_interval_s=0.5)
    assert np.isnan(steps[len(points):]).all()
    np.testing.assert_allclose(steps[:len(points)][dynamic], np.tile([4.0, -1.0], (dynamic.sum(), 1)), atol=0.15)


def test_sub_cell_displacement_and_two_objects():
    car = _outline(4.5, 1.8) + np.r_[-8.0, -6.0, 0.0]
    cyclist = _outline(1.8, 0.8) + np.r_[6.0, 6.0, 0.0]
    frames = _scene([(car, (1.2, 0.3)), (cyclist, (0.0, -1.6))])
    steps = _register(frames)
    np.testing.assert_allclose(steps[:len(car)], np.tile([1.2, 0.3], (len(car), 1)), atol=0.15)
    np.testing.assert_allclose(steps[len(car):len(car) + len(cyclist)], np.tile([0.0, -1.6], (len(cyclist), 1)),
                               atol=0.15)


def test_long_object_seen_from_one_side_does_not_slide_along_itself():
    """A bus seen as one 12 m side: moved points still lie on the next frame's side for most shifts along it; only
    the distance back from the next frame's points to the moved ones pins the ends down."""
    side = np.c_[np.arange(-6.0, 6.0, 0.1), np.full(120, 4.0), np.zeros(120)]
    frames = _scene([(side, (3.0, 0.0))])
    steps = _register(frames)
    np.testing.assert_allclose(steps[:len(side)], np.tile([3.0, 0.0], (len(side), 1)), atol=0.2)


def test_small_poor_and_ambiguous_clusters_stay_unlabelled():
    speck = np.array([[2.0, 2.0, 0.0], [2.1, 2.0, 0.0]])  # one cell: below min_cells
    assert np.isnan(_register(_scene([(speck, (3.0, 0.0))]))[:2]).all()
    # A car whose next frames hold nothing like it: no shift fits.
    car = _outline(4.5, 1.8)
    frames = _scene([(car, (2.0, 0.0))])
    for t in FRAMES:
        points, dynamic = frames[t]
        frames[t] = (points[~dynamic], dynamic[~dynamic])
        frames[t] = (np.r_[frames[t][0], [[15.0, -15.0, 0.0]]].astype(np.float32), np.r_[frames[t][1], True])
    assert np.isnan(_register(frames)[:len(car)]).all()
    # The next frame holds the car twice, 3 m ahead and 3 m behind: either shift fits as well as the other.
    car_points = car.astype(np.float32)
    twins = np.concatenate([car_points + np.float32([3.0, 0.0, 0.0]), car_points - np.float32([3.0, 0.0, 0.0])])
    ambiguous = register_clusters(car_points, np.ones(len(car), bool), {1: (twins, np.ones(len(twins), bool))},
                                  frame_interval_s=0.5)
    assert np.isnan(ambiguous).all()
    # With only the one ahead, the same search is sure.
    ahead = twins[:len(car)]
    sure = register_clusters(car_points, np.ones(len(car), bool), {1: (ahead, np.ones(len(ahead), bool))},
                             frame_interval_s=0.5)
    np.testing.assert_allclose(sure, np.tile([3.0, 0.0], (len(car), 1)), atol=0.15)


def test_bad_input_is_refused_with_the_value():
    frames = _scene([(_outline(4.5, 1.8), (1.0, 0.0))])
    points, dynamic = frames[0]
    with pytest.raises(ValueError, match=r"dynamic \(N,\)"):
        register_clusters(points, dynamic[:-1], {1: frames[1]}, frame_interval_s=0.5)
    with pytest.raises(ValueError, match="frame_interval_s must be > 0 s, got 0"):
        register_clusters(points, dynamic, {1: frames[1]}, frame_interval_s=0.0)
    with pytest.raises(ValueError, match="cell_m"):
        RegistrationConfig(cell_m=0.0)
    with pytest.raises(ValueError, match="min_cells"):
        RegistrationConfig(min_cells=0)
    # Nothing dynamic anywhere: every point unlabelled, no error.
    assert np.isnan(register_clusters(points, np.zeros_like(dynamic), {1: frames[1]}, frame_interval_s=0.5)).all()


@pytest.mark.parametrize("norm,expected", [("squared", (2.5 + 10.0 + 2.5) / 3), ("l1", (1.5 + 3.0 + 1.5) / 3)])
def test_registration_loss_hand_value_and_gradient(norm, expected):
    flows = torch.zeros(3, 3, 2, requires_grad=True)  # horizons of frames (1, 2, -1), three points
    registered = torch.tensor([[1.0, 0.0], [float("nan"), float("nan")], [0.0, -2.0]])
    batch = torch.tensor([0, 0, 1])
    loss = registration_loss(flows, registered=registered, frames=(1, 2, -1), batch=batch, num_windows=2, norm=norm)
    # Frame t: window 0 misses t x (1, 0), window 1 t x (0, -2); squared: (t^2 + 4 t^2) / 2, L1: (|t| + 2 |t|) / 2.
    assert float(loss.detach()) == pytest.approx(expected)
    loss.backward()
    assert flows.grad[:, 1].abs().sum() == 0  # the unlabelled point gets no gradient
    assert float(flows.grad[0, 0, 0]) < 0 and float(flows.grad[1, 2, 1]) > 0
    with pytest.raises(ValueError, match=r"registered must be \(3, 2\)"):
        registration_loss(flows, registered=registered[:2], frames=(1, 2, -1), batch=batch, num_windows=2)
    with pytest.raises(ValueError, match="norm must be one of"):
        registration_loss(flows, registered=registered, frames=(1, 2, -1), batch=batch, num_windows=2, norm="l2")


def test_registration_loss_averaged_over_cells_counts_each_cell_once():
    flows = torch.zeros(1, 4, 2, requires_grad=True)  # one horizon (frame 1), four registered points
    registered = torch.tensor([[1.0, 0.0], [1.0, 0.0], [1.0, 0.0], [0.0, 3.0]])
    batch = torch.tensor([0, 0, 0, 0])
    cells = torch.tensor([7, 7, 7, 9])  # three points of a close object share a cell, a far one has its own
    by_points = registration_loss(flows, registered=registered, frames=(1,), batch=batch, num_windows=1, norm="l1")
    by_cells = registration_loss(flows, registered=registered, frames=(1,), batch=batch, num_windows=1, norm="l1",
                                 cells=cells)
    assert float(by_points.detach()) == pytest.approx((1 + 1 + 1 + 3) / 4)
    assert float(by_cells.detach()) == pytest.approx((1 + 3) / 2)
    by_cells.backward()
    # The far point's gradient is as large as the three close points' together.
    assert flows.grad[0, 3].abs().sum() == pytest.approx(flows.grad[0, :3].abs().sum())
    # The same cell number in two windows is two cells; each window is averaged first.
    two = registration_loss(torch.zeros(1, 3, 2), registered=registered[:3] * torch.tensor([[1.0], [1.0], [2.0]]),
                            frames=(1,), batch=torch.tensor([0, 0, 1]), num_windows=2, norm="l1",
                            cells=torch.tensor([5, 5, 5]))
    assert float(two) == pytest.approx((1 + 2) / 2)
    with pytest.raises(ValueError, match=r"cells must be \(4,\)"):
        registration_loss(flows, registered=registered, frames=(1,), batch=batch, num_windows=1, cells=cells[:2])
    with pytest.raises(ValueError, match="registration_average"):
        LossConfig(registration_average="pillars")


def test_unlabelled_points_of_a_later_frame_can_be_the_counterparts():
    from selfsup_motion_ros.labels.mask import IGNORE
    from selfsup_motion_ros.training.batches import register_window

    car, other = _outline(4.5, 1.8) + np.r_[-4.0, 2.0, 0.0], _outline(4.5, 1.8) + np.r_[8.0, -9.0, 0.0]
    frames = _scene([(car, (3.0, 0.0)), (other, (0.0, 2.0))])
    window = LabelledWindow.from_steps(frames, pieces=np.full(len(frames[0][0]), -1))
    steps = list(np.round(window.frame_offsets / 0.5).astype(int))
    for t in (1, 2):  # no camera labelled the car in the later frames (the other car they did)
        window.frame_masks[steps.index(t)][:len(car)] = IGNORE
    dynamic = np.zeros(len(frames[0][0]), bool)
    dynamic[:len(car)] = True
    strict = register_window(window, frames=FRAMES, frame_interval_s=0.5, config=RegistrationConfig())
    assert np.isnan(strict[dynamic]).all()  # its counterparts are missing from two frames of three: a poor match
    lenient = register_window(window, frames=FRAMES, frame_interval_s=0.5,
                              config=RegistrationConfig(unlabelled_targets=True))
    np.testing.assert_allclose(lenient[dynamic], np.tile([3.0, 0.0], (dynamic.sum(), 1)), atol=0.15)


def test_collate_registers_before_the_grid_crop_and_the_loss_uses_it():
    from selfsup_motion_ros.core.bev import GridConfig
    from selfsup_motion_ros.model.losses import SelfSupervisedLoss

    grid = GridConfig(x_range=(-8.0, 8.0), y_range=(-8.0, 8.0), z_range=(-3.0, 2.0), cell_size=0.5)
    car = _outline(4.5, 1.8) + np.r_[-4.0, 2.0, 0.0]
    frames = _scene([(car, (3.0, 0.0))])
    window = LabelledWindow.from_steps(frames, pieces=np.full(len(frames[0][0]), -1))
    batch = collate_windows([window], frames=(1, 2, -1), grid=grid, registration=RegistrationConfig())
    labelled = torch.isfinite(batch.registered[:, 0])
    assert bool(labelled.any()) and torch.equal(labelled, batch.dynamic)
    assert torch.allclose(batch.registered[labelled], torch.tensor([3.0, 0.0]), atol=0.2)
    # A registration given with the window is used as it is.
    given = [np.full((len(frames[0][0]), 2), 7.0, np.float32)]
    assert float(collate_windows([window], frames=(1, 2, -1), grid=grid, registration=RegistrationConfig(),
                                 registered=given).registered.max()) == 7.0
    loss = SelfSupervisedLoss(LossConfig(registration_weight=1.0, registration_norm="l1", chamfer_weight=0,
                                         rigidity_weight=0, temporal_weight=0), horizons_s=(0.5, 1.0, -0.5))
    zero = torch.zeros(1, 3, 2, grid.height, grid.width)
    assert float(loss(zero, batch)["registration"]) == pytest.approx(3.0 * (1 + 2 + 1) / 3, abs=0.3)
    with pytest.raises(ValueError, match="registration_norm"):
        LossConfig(registration_norm="huber")
    plain = collate_windows([window], frames=(1, 2, -1), grid=grid)
    with pytest.raises(ValueError, match="collated with registration"):
        loss(zero, plain)
