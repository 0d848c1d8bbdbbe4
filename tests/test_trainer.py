"""The trainer on tiny synthetic windows: the loss goes down, bad steps are skipped and counted, checkpoints
resume exactly, and two DDP ranks under torchrun end with the same parameters."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
import torch
import yaml

from selfsup_motion_ros.config import load_config
from selfsup_motion_ros.data.gt_samples import GtSample
from selfsup_motion_ros.labels.window import LabelledWindow
from selfsup_motion_ros.training.batches import supervised_batch
from selfsup_motion_ros.training.replay_buffer import ReplayBuffer
from selfsup_motion_ros.training.trainer import Trainer, parameter_digest

TINY = {"grid": {"x_range": [-8.0, 8.0], "y_range": [-8.0, 8.0]}, "model": {"width_mult": 0.125},
        "train": {"batch_size": 2, "epochs": 1, "lr": 0.002, "checkpoint_every_steps": 1000, "num_threads": 1}}


def _window(seed: int, *, target_shift_m: float = 0.0) -> LabelledWindow:
    """A car-sized cluster moving +x at 4 m/s over a static ground patch, seen at -1.0 ... +1.0 s."""
    rng = np.random.default_rng(seed)
    car = np.c_[rng.uniform(-1.0, 1.0, (150, 1)), rng.uniform(-0.5, 0.5, (150, 1)), rng.uniform(-1.5, 0, (150, 1))]
    ground = np.c_[rng.uniform(-7, 7, (400, 2)), np.full((400, 1), -1.8)]
    start = np.array([2.0, 3.0, 0.0]) + rng.normal(0, 0.3, 3) * [1, 1, 0]

    def frame(t: float) -> np.ndarray:
        pts = np.r_[car + start + [4.0 * t + (target_shift_m if t > 0 else 0.0), 0, 0], ground]
        return np.c_[pts, np.full(len(pts), 0.5)].astype(np.float32)

    mask = np.r_[np.ones(150), np.zeros(400)].astype(np.int8)
    offsets = np.array([0.0, -0.5, 0.5, 1.0])
    return LabelledWindow(
        stamp_ns=10**18 + seed, frame_offsets=offsets, frame_stamps_ns=(offsets * 1e9).astype(np.int64) + 10**18,
        frame_points=[frame(t) for t in offsets], frame_masks=[mask] * 4,
        pieces=np.r_[np.zeros(150), -np.ones(400)].astype(np.int32), frame_poses=np.stack([np.eye(4)] * 4),
        input_offsets=np.array([-1.0, -0.5, 0.0]), input_stamps_ns=np.array([0, 1, 2]) + 10**18,
        input_points=[frame(t) for t in (-1.0, -0.5, 0.0)], input_poses=np.stack([np.eye(4)] * 3))


def test_steps_reduce_the_self_supervised_loss():
    trainer = Trainer(load_config(overrides=TINY))
    windows = [_window(0), _window(1)]
    losses = [trainer.step(windows).losses["total"] for _ in range(12)]
    assert losses[-1] < 0.8 * losses[0], losses
    assert trainer.stats.steps == 12 and not trainer.stats.skipped


def test_labelled_windows_are_registered_when_the_term_is_on():
    """Online windows (from the replay buffer) take the registration term too: each batch registers its clusters."""
    trainer = Trainer(load_config(overrides={**TINY, "loss": {"registration_weight": 1.0}}))
    windows = [_window(0), _window(1)]
    losses = [trainer.step(windows).losses for _ in range(8)]
    # At zero flow the car's 2 m per 0.5 s step is missed by 2, 4 and 2 m at frames +1, +2, -1: squared 4, 16, 4.
    assert 4.0 < losses[0]["registration"] < 12.0
    assert losses[-1]["registration"] < losses[0]["registration"]


STATE = {**TINY, "model": {**TINY["model"], "motion_state": True}, "loss": {"state_weight": 1.0}}


def test_state_head_learns_the_pseudo_states_and_gates_the_car_open():
    """The state head learns moving (the car's pseudo-dynamic cells) against still (the ground)."""
    trainer = Trainer(load_config(overrides={**STATE, "train": {**TINY["train"], "lr": 0.01}}))
    windows = [_window(0), _window(1)]
    losses = [trainer.step(windows).losses for _ in range(25)]
    assert losses[-1]["state"] < 0.6 * losses[0]["state"], [x["state"] for x in losses]
    model = trainer.model.eval()
    from selfsup_motion_ros.model.inputs import pack_sweeps
    with torch.no_grad():
        _, logit = model(*pack_sweeps([_window(0).input_points]), 1, with_state=True)
    cells = trainer.config.grid.linear_cell_of(_window(0).input_points[-1][:, :3])
    moving = logit.reshape(-1)[torch.from_numpy(cells[:150][cells[:150] >= 0])]
    still = logit.reshape(-1)[torch.from_numpy(cells[150:][cells[150:] >= 0])]
    assert moving.mean() > still.mean() + 1.0


def test_state_head_and_its_weight_go_together_and_init_adds_a_fresh_head(tmp_path):
    with pytest.raises(ValueError, match="trained by, and only by, loss.state_weight"):
        Trainer(load_config(overrides={**TINY, "model": {**TINY["model"], "motion_state": True}}))
    with pytest.raises(ValueError, match="trained by, and only by, loss.state_weight"):
        Trainer(load_config(overrides={**TINY, "loss": {"state_weight": 1.0}}))
    plain = Trainer(load_config(overrides=TINY))
    plain.step([_window(0), _window(1)])
    from selfsup_motion_ros.training.checkpoint import load_checkpoint
    checkpoint = load_checkpoint(plain.save(tmp_path / "plain"))
    with_state = Trainer(load_config(overrides=STATE))
    with_state.load(checkpoint, weights_only=True)  # the motion model's weights, a fresh state head
    assert torch.equal(with_state.model.net.head.out.weight, plain.model.net.head.out.weight)
    state_checkpoint = load_checkpoint(with_state.save(tmp_path / "state"))
    with pytest.raises(ValueError, match="does not fit this model: missing"):
        plain.load(state_checkpoint, weights_only=True)  # a state head's weights into a model without one


def test_a_trained_state_head_stays_as_it_is_at_state_weight_zero(tmp_path):
    """A fine-tune with ``state_weight`` 0 moves the motion model and leaves a trained state head untouched (no
    gradient, no weight decay; its BatchNorm statistics follow ``freeze_norm_stats``); a new model's head is
    refused untrained."""
    from selfsup_motion_ros.training.checkpoint import load_checkpoint
    trained = Trainer(load_config(overrides=STATE))
    trained.step([_window(0), _window(1)])
    checkpoint = load_checkpoint(trained.save(tmp_path / "state"))
    still_head = {**STATE, "loss": {"state_weight": 0.0}}
    with pytest.raises(ValueError, match="trained by, and only by, loss.state_weight"):
        Trainer(load_config(overrides=still_head))
    fine_tune = Trainer(load_config(overrides=still_head), state_head_trained=True)
    fine_tune.load(checkpoint, weights_only=True)
    result = fine_tune.step([_window(0), _window(1)])
    assert result.skipped is None and "state" not in result.losses
    for name, value in fine_tune.model.named_parameters():
        if name.startswith("net.state_head."):
            assert torch.equal(value.detach(), checkpoint.model_state[name]), name
    assert not torch.equal(fine_tune.model.net.head.out.weight, checkpoint.model_state["net.head.out.weight"])
    plain = load_checkpoint(Trainer(load_config(overrides=TINY)).save(tmp_path / "plain"))
    with pytest.raises(ValueError, match="has no motion-state head, and loss.state_weight 0"):
        Trainer(load_config(overrides=still_head), state_head_trained=True).load(plain, weights_only=True)


ANCHORED = {**TINY, "train": {**TINY["train"], "anchor_decay": 100.0}}  # lr 0.002 x 100: a fifth of the way back


def test_the_anchor_pulls_each_weight_back_a_share_of_its_way_to_the_start(tmp_path):
    """``train.anchor_decay``: a fine-tune's weights go back toward those it was loaded with by lr x anchor_decay
    of the distance after each step (hand-computed on weights moved by hand), and 12 steps end nearer the start
    than without it; a model trained from scratch has no start to go back to."""
    from selfsup_motion_ros.training.checkpoint import load_checkpoint
    start = load_checkpoint(Trainer(load_config(overrides=TINY)).save(tmp_path / "start"))
    anchored = Trainer(load_config(overrides=ANCHORED))
    anchored.load(start, weights_only=True)
    with torch.no_grad():
        for p in anchored.model.parameters():
            p.add_(1.0)
    anchored._pull_to_anchor()
    for name, p in anchored.model.named_parameters():
        torch.testing.assert_close(p.detach(), start.model_state[name] + 0.8, msg=name)

    def distance_after_steps(config: dict) -> float:
        trainer = Trainer(load_config(overrides=config))
        trainer.load(start, weights_only=True)
        for _ in range(12):
            trainer.step([_window(0, target_shift_m=1.0), _window(1, target_shift_m=1.0)])
        return sum(float((p.detach() - start.model_state[n]).square().sum())
                   for n, p in trainer.model.named_parameters())

    free, held = distance_after_steps(TINY), distance_after_steps(ANCHORED)
    assert held < 0.5 * free, (held, free)


def test_a_fresh_state_head_is_anchored_where_it_starts(tmp_path):
    """A checkpoint without a motion-state head, fine-tuned with one: the motion model is anchored to the
    checkpoint's weights and the fresh head to its own initial ones."""
    from selfsup_motion_ros.training.checkpoint import load_checkpoint
    plain = load_checkpoint(Trainer(load_config(overrides=TINY)).save(tmp_path / "plain"))
    with_state = Trainer(load_config(overrides={**STATE, "train": ANCHORED["train"]}))
    with_state.load(plain, weights_only=True)
    for (name, value), anchor in zip(with_state.model.named_parameters(), with_state._anchor):
        expected = plain.model_state[name] if name in plain.model_state else value.detach()
        assert name.startswith("net.state_head.") != (name in plain.model_state), name
        assert torch.equal(anchor, expected), name


def test_an_anchor_pull_past_the_start_is_refused():
    with pytest.raises(ValueError, match="anchor_decay must be at most 1 .* got 0.002 x 1000"):
        load_config(overrides={**TINY, "train": {**TINY["train"], "anchor_decay": 1000.0}})


def test_supervised_runs_train_the_state_head_on_ground_truth_states():
    config = load_config(overrides={**STATE, "train": {**TINY["train"], "mode": "supervised", "lr": 0.01}})
    trainer = Trainer(config)
    samples = [_gt_sample(_window(0), config.grid), _gt_sample(_window(1), config.grid)]
    losses = [trainer.step(samples).losses for _ in range(12)]
    assert set(losses[0]) == {"motion", "state", "total"}
    assert losses[-1]["state"] < losses[0]["state"]


def _gt_sample(window: LabelledWindow, grid) -> GtSample:
    """The ground truth of ``_window``: the car's cells move +x at 4 m/s, every other occupied cell is background."""
    current = window.input_points[-1]
    cells = grid.linear_cell_of(current[:, :3])
    occupied = np.zeros(grid.height * grid.width, bool)
    occupied[cells[cells >= 0]] = True
    foreground = np.zeros_like(occupied)
    car_cells = cells[:150]
    foreground[car_cells[car_cells >= 0]] = True
    horizons = (0.5, 1.0, -0.5)
    displacement = np.zeros((3, grid.height * grid.width, 2), np.float32)
    displacement[:, foreground, 0] = np.array(horizons, np.float32)[:, None] * 4.0
    shape = grid.shape
    return GtSample(stamp_ns=window.stamp_ns, frames=window.input_points, displacement=displacement.reshape(3, *shape, 2),
                    valid=occupied.reshape(shape), non_empty=occupied.reshape(shape),
                    foreground=foreground.reshape(shape), horizons_s=horizons)


def test_supervised_batch_weighs_background_cells():
    grid = load_config(overrides=TINY).grid
    sample = _gt_sample(_window(0), grid)
    _, target, valid, weight = supervised_batch([sample], (0.5, 1.0, -0.5), device="cpu", background_weight=0.005)
    assert target.shape == (1, 3, 2, *grid.shape) and valid.shape == weight.shape == (1, *grid.shape)
    assert torch.equal(weight[0] == 1.0, torch.from_numpy(sample.foreground))
    assert torch.all(weight[0][~torch.from_numpy(sample.foreground)] == 0.005)
    assert torch.allclose(target[0, 1, 0][weight[0] == 1.0], torch.tensor(4.0))  # +x 4 m at 1.0 s


def test_supervised_steps_reduce_the_loss_on_moving_cells():
    config = load_config(overrides={**TINY, "train": {**TINY["train"], "mode": "supervised", "lr": 0.01}})
    trainer = Trainer(config)
    samples = [_gt_sample(_window(0), config.grid), _gt_sample(_window(1), config.grid)]
    losses = [trainer.step(samples).losses["total"] for _ in range(12)]
    assert losses[-1] < 0.8 * losses[0], losses


def test_exploding_loss_is_skipped_and_weights_untouched():
    # The squared Chamfer turns an 11.5 m target shift into a loss far above 5x the median (L1 grows only linearly).
    trainer = Trainer(load_config(overrides={**TINY, "train": {**TINY["train"], "explode_factor": 5.0},
                                             "loss": {"chamfer_form": "symmetric_squared"}}))
    for _ in range(10):
        trainer.step([_window(0), _window(1)])
    before = parameter_digest(trainer.model).clone()
    result = trainer.step([_window(2, target_shift_m=-11.5), _window(3, target_shift_m=-11.5)])
    assert result.skipped == "exploding_loss"
    assert trainer.stats.skipped == {"exploding_loss": 1}
    assert torch.equal(parameter_digest(trainer.model), before)


def test_checkpoint_resume_continues_exactly(tmp_path):
    config = load_config(overrides=TINY)
    windows = [_window(i) for i in range(4)]
    trainer = Trainer(config)
    trainer.step(windows[:2])
    trainer.batch_in_epoch = 1
    trainer.save(tmp_path)
    resumed = Trainer.resume_or_new(config, tmp_path)
    assert (resumed.stats.steps, resumed.batch_in_epoch) == (1, 1)
    assert torch.equal(parameter_digest(resumed.model), parameter_digest(trainer.model))
    a, b = trainer.step(windows[2:]), resumed.step(windows[2:])
    assert a.losses["total"] == pytest.approx(b.losses["total"], rel=1e-5)
    assert torch.allclose(parameter_digest(resumed.model), parameter_digest(trainer.model), rtol=1e-5)


def test_two_ddp_ranks_agree(tmp_path):
    windows = tmp_path / "windows.sqlite"
    with ReplayBuffer(windows, max_windows=100, max_bytes=10**9) as buffer:
        for i in range(8):
            buffer.add(_window(i).to_bytes(), stamp_ns=i, scene="tiny", window_id=f"w{i}")
    config = tmp_path / "tiny.yaml"
    config.write_text(yaml.safe_dump({**TINY, "train": {**TINY["train"], "epochs": 2}}))
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MASTER_ADDR": "127.0.0.1"}
    proc = subprocess.run(
        [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_addr", "127.0.0.1",
         "--master_port", str(29500 + os.getpid() % 1000), "-m", "selfsup_motion_ros.cli", "train",
         "--windows", str(windows), "--config", str(config), "--out", str(tmp_path / "run")],
        env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert proc.stdout.count("parameters agree across ranks") == 2
    assert (tmp_path / "run" / "checkpoints").is_dir()


@pytest.mark.parametrize("freeze", [False, True])
def test_freeze_norm_stats_keeps_batchnorm_statistics(freeze):
    trainer = Trainer(load_config(overrides={**TINY, "train": {**TINY["train"], "freeze_norm_stats": freeze}}))
    norms = [m for m in trainer.model.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    before = [m.running_mean.clone() for m in norms]
    weights = parameter_digest(trainer.model).clone()
    trainer.step([_window(0), _window(1)])
    unchanged = all(torch.equal(m.running_mean, b) for m, b in zip(norms, before))
    assert norms and unchanged == freeze
    assert not torch.equal(parameter_digest(trainer.model), weights)  # the weights train either way
