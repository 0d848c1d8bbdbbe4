"""The trainer node on a real replay buffer: a NaN step is skipped and reported, a window the model cannot take does
not end training, no checkpoint holds NaN, and destroy_node() writes the final checkpoint."""

from __future__ import annotations

import time

import numpy as np
import pytest
import torch
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

from selfsup_motion_ros.adapters.diagnostics import diagnostic_array_to_health
from selfsup_motion_ros.config import load_config
from selfsup_motion_ros.core.health import WARN
from selfsup_motion_ros.labels.window import LabelledWindow
from selfsup_motion_ros.nodes.trainer import TrainerNode
from selfsup_motion_ros.training.checkpoint import latest_checkpoint, list_checkpoints, load_checkpoint
from selfsup_motion_ros.training.replay_buffer import ReplayBuffer
from selfsup_motion_ros.training.trainer import Trainer

# Real rclpy graphs whose timing depends on the load of the (2-core) machine: a run that misses a deadline is
# retried, a real failure fails every try.
pytestmark = pytest.mark.flaky(reruns=2)

S = 1_000_000_000
T0 = 1_700_000_000 * S
SMALL = {"grid": {"x_range": [-16.0, 16.0], "y_range": [-16.0, 16.0]}, "model": {"width_mult": 0.125}}


def _window(i: int, *, intensity: float = 0.5) -> LabelledWindow:
    """A static scene seen from a standing ego: the same 1500 points in every frame, all labelled static."""
    rng = np.random.default_rng(i)
    points = np.c_[rng.uniform(-15.0, 15.0, (1500, 2)), rng.uniform(-2.0, 1.0, (1500, 1)),
                   np.full((1500, 1), intensity)].astype(np.float32)
    stamp = T0 + i * S // 2
    frame_offsets, input_offsets = np.array([0.0, -0.5, 0.5, 1.0]), np.array([-1.0, -0.5, 0.0])
    return LabelledWindow(
        stamp_ns=stamp, frame_offsets=frame_offsets,
        frame_stamps_ns=(stamp + frame_offsets * S).astype(np.int64), frame_points=[points] * 4,
        frame_masks=[np.zeros(1500, np.int8)] * 4, pieces=np.full(1500, -1, np.int32),
        frame_poses=np.stack([np.eye(4)] * 4), input_offsets=input_offsets,
        input_stamps_ns=(stamp + input_offsets * S).astype(np.int64), input_points=[points] * 3,
        input_poses=np.stack([np.eye(4)] * 3))


def _fill(path, windows: list[LabelledWindow]) -> None:
    with ReplayBuffer(path, max_windows=100, max_bytes=1 << 30) as buffer:
        for w in windows:
            buffer.add(w.to_bytes(), stamp_ns=w.stamp_ns, scene="test", window_id=str(w.stamp_ns))


def _spin_until(executor, predicate, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while not predicate() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    return predicate()


@pytest.fixture
def trainer_rig(ros_context, tmp_path):
    """A trainer node (no periodic checkpoints) whose buffer does not exist yet, and a /diagnostics listener."""
    config_file = tmp_path / "small.yaml"
    config_file.write_text(yaml.safe_dump(SMALL))
    node = TrainerNode(context=ros_context, config_file=str(config_file), buffer_path=str(tmp_path / "replay.sqlite"),
                       checkpoint_dir=str(tmp_path / "checkpoints"), batch_size=1, min_windows=3,
                       checkpoint_period_s=3600.0, diagnostics_period_s=0.2, from_scratch=True)
    listener = Node("trainer_test_listener", context=ros_context)
    diagnostics = []
    listener.create_subscription(DiagnosticArray, "/diagnostics", diagnostics.append, 10)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    executor.add_node(listener)
    alive = [node, listener]

    def stop_trainer() -> None:
        executor.remove_node(node)
        alive.remove(node)
        node.destroy_node()

    yield node, executor, diagnostics, tmp_path, stop_trainer
    executor.shutdown()
    for n in alive:
        n.destroy_node()


def test_nan_step_is_skipped_reported_and_final_checkpoint_written(trainer_rig, monkeypatch):
    node, executor, diagnostics, tmp_path, stop_trainer = trainer_rig
    bad_stamp = _window(2).stamp_ns  # seq 3: trained on (seq 4 is held back for scoring candidates)
    real_losses = node.trainer._losses

    def losses(samples):  # the loss of the batch holding window 2 turns NaN, as a diverging model's would
        terms = real_losses(samples)
        if any(w.stamp_ns == bad_stamp for w in samples):
            terms = {**terms, "total": terms["total"] * float("nan")}
        return terms

    monkeypatch.setattr(node.trainer, "_losses", losses)
    _fill(tmp_path / "replay.sqlite", [_window(i) for i in range(4)])
    assert _spin_until(executor, lambda: node.trainer.stats.skipped.get("non_finite_loss", 0) >= 1
                       and node.counts["steps_taken"] >= 3, 60.0), node.health().values
    assert _spin_until(executor, lambda: any(h.values.get("skipped.non_finite_loss")
                                             for m in diagnostics for h in diagnostic_array_to_health(m)[1]), 5.0)
    health = node.health()
    assert health.level == WARN and int(health.values["skipped.non_finite_loss"]) >= 1
    assert list_checkpoints(tmp_path / "checkpoints") == []  # the period is an hour: nothing written yet

    stop_trainer()  # writes the final checkpoint
    (version, path), = list_checkpoints(tmp_path / "checkpoints")
    checkpoint = load_checkpoint(path)
    assert checkpoint.step == node.trainer.stats.steps >= 3
    assert checkpoint.extra["skipped"]["non_finite_loss"] >= 1
    assert all(torch.isfinite(t).all() for t in checkpoint.model_state.values())
    assert all(torch.isfinite(torch.as_tensor(v)).all() for state in checkpoint.optimizer_state["state"].values()
               for v in state.values())


def test_window_the_model_cannot_take_does_not_end_training(trainer_rig):
    node, executor, _, tmp_path, stop_trainer = trainer_rig
    # A window with non-finite intensities (a broken driver): the model refuses it, the batch is skipped.
    unreadable = _window(9, intensity=np.inf)
    assert np.isinf(LabelledWindow.from_bytes(unreadable.to_bytes()).input_points[0][:, 3]).all()
    _fill(tmp_path / "replay.sqlite", [_window(0), _window(1), unreadable])
    assert _spin_until(executor, lambda: node.counts["bad_batches"] >= 1, 60.0), node.health().values
    steps = node.counts["steps_taken"]
    assert _spin_until(executor, lambda: node.counts["steps_taken"] >= steps + 2, 60.0), "training stopped"
    assert node.worker.alive
    assert node.health().level == WARN and int(node.health().values["bad_batches"]) >= 1

    stop_trainer()  # writes the final checkpoint
    checkpoint = load_checkpoint(tmp_path / "checkpoints")
    assert checkpoint.step == node.trainer.stats.steps
    assert all(torch.isfinite(t).all() for t in checkpoint.model_state.values())


def test_a_restarted_trainer_resumes_its_steps_and_optimiser_and_never_starts_from_nothing(trainer_rig):
    node, executor, _, tmp_path, stop_trainer = trainer_rig
    _fill(tmp_path / "replay.sqlite", [_window(i) for i in range(3)])
    assert _spin_until(executor, lambda: node.counts["steps_taken"] >= 2, 60.0), node.health().values
    stop_trainer()  # the final checkpoint, as after a clean stop; a kill -9 leaves the last periodic one
    saved = load_checkpoint(tmp_path / "checkpoints")
    config_file = tmp_path / "small.yaml"
    again = TrainerNode(context=node.context, config_file=str(config_file), buffer_path=str(tmp_path / "x.sqlite"),
                        checkpoint_dir=str(tmp_path / "checkpoints"), batch_size=1, diagnostics_period_s=0.2)
    try:
        assert again.trainer.stats.steps == saved.step >= 2
        assert again.trainer.optimizer.state_dict()["state"]  # Adam moments came back, not a fresh optimiser
    finally:
        again.destroy_node()
    with pytest.raises(ValueError, match="from_scratch"):
        TrainerNode(context=node.context, config_file=str(config_file), buffer_path=str(tmp_path / "y.sqlite"),
                    checkpoint_dir=str(tmp_path / "empty"), batch_size=1)


def test_fine_tuning_takes_its_own_learning_rate(ros_context, tmp_path):
    config_file = tmp_path / "small.yaml"
    config_file.write_text(yaml.safe_dump({**SMALL, "train": {"lr": 0.002}}))
    common = dict(context=ros_context, config_file=str(config_file), buffer_path=str(tmp_path / "replay.sqlite"),
                  batch_size=1, from_scratch=True)
    for lr, expected in ((1e-4, 1e-4), (0.0, 0.002)):  # 0: the config's train.lr
        node = TrainerNode(checkpoint_dir=str(tmp_path / f"checkpoints-{lr}"), lr=lr, **common)
        try:
            assert [group["lr"] for group in node.trainer.optimizer.param_groups] == [expected]
        finally:
            node.destroy_node()


def test_fine_tuning_scales_the_registration_term(ros_context, tmp_path):
    config_file = tmp_path / "small.yaml"
    config_file.write_text(yaml.safe_dump({**SMALL, "loss": {"registration_weight": 0.8}}))
    common = dict(context=ros_context, config_file=str(config_file), buffer_path=str(tmp_path / "replay.sqlite"),
                  batch_size=1, from_scratch=True)
    for scale, expected in ((0.25, 0.2), (1.0, 0.8), (0.0, 0.0)):
        node = TrainerNode(checkpoint_dir=str(tmp_path / f"checkpoints-{scale}"), registration_scale=scale, **common)
        try:
            assert node.trainer._self_supervised.config.registration_weight == pytest.approx(expected)
        finally:
            node.destroy_node()
    with pytest.raises(ValueError, match="registration_scale must be >= 0, got -0.5"):
        TrainerNode(checkpoint_dir=str(tmp_path / "bad"), registration_scale=-0.5, **common)


def test_fine_tuning_can_keep_the_state_head(ros_context, tmp_path):
    """``state_scale`` 0 fine-tunes a checkpoint without its state loss; from scratch it is refused."""
    config_file = tmp_path / "small.yaml"
    state = {**SMALL, "model": {**SMALL["model"], "motion_state": True}, "loss": {"state_weight": 1.0}}
    config_file.write_text(yaml.safe_dump(state))
    common = dict(context=ros_context, config_file=str(config_file), buffer_path=str(tmp_path / "replay.sqlite"),
                  batch_size=1, state_scale=0.0)
    with pytest.raises(ValueError, match="trained by, and only by, loss.state_weight"):
        TrainerNode(checkpoint_dir=str(tmp_path / "scratch"), from_scratch=True, **common)
    start = Trainer(load_config(config_file)).save(tmp_path / "start")
    node = TrainerNode(checkpoint_dir=str(tmp_path / "fine-tune"), init_checkpoint=str(start), **common)
    try:
        assert node.trainer._self_supervised.config.state_weight == 0.0
    finally:
        node.destroy_node()


def test_fine_tuning_is_anchored_to_the_initial_checkpoint_also_after_a_restart(ros_context, tmp_path):
    """``anchor_decay`` pulls toward the weights adaptation began from: the initial checkpoint's, and after a
    restart (which resumes the newest checkpoint) still the initial one's, not the resumed ones; the review's
    start is the same."""
    config_file = tmp_path / "small.yaml"
    config_file.write_text(yaml.safe_dump({**SMALL, "train": {"lr": 0.002}}))
    start = Trainer(load_config(config_file)).save(tmp_path / "start")
    initial = load_checkpoint(start).model_state
    _fill(tmp_path / "replay.sqlite", [_window(i) for i in range(3)])
    common = dict(context=ros_context, config_file=str(config_file), buffer_path=str(tmp_path / "replay.sqlite"),
                  checkpoint_dir=str(tmp_path / "checkpoints"), init_checkpoint=str(start), batch_size=1,
                  anchor_decay=50.0)
    node = TrainerNode(start=False, **common)
    try:
        assert node.trainer.config.train.anchor_decay == 50.0
        node._step(node._sample(node._open_buffer()))
        node.save()
    finally:
        node.destroy_node()
    again = TrainerNode(start=False, **common)
    try:
        assert again.trainer.stats.steps >= 1
        resumed = dict(again.trainer.model.named_parameters())
        assert any(not torch.equal(resumed[n].detach(), initial[n]) for n in resumed)
        for (name, _), anchor in zip(again.trainer.model.named_parameters(), again.trainer._anchor):
            assert torch.equal(anchor, initial[name]), name
        # The review's start is the initial checkpoint too, not the served one it resumes with.
        assert all(torch.equal(again.gate.start[n], initial[n]) for n in initial)
    finally:
        again.destroy_node()


def test_a_checkpoint_that_cannot_be_written_is_counted_and_retried(trainer_rig, monkeypatch):
    node, executor, _, tmp_path, stop_trainer = trainer_rig
    _fill(tmp_path / "replay.sqlite", [_window(i) for i in range(3)])
    assert _spin_until(executor, lambda: node.counts["steps_taken"] >= 1, 60.0), node.health().values
    real_save = node.trainer.save

    def disk_full(directory):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(node.trainer, "save", disk_full)
    assert node.save() is None and node.counts["checkpoint_write_errors"] == 1
    health = node.health()
    assert health.level == WARN and "No space left on device" in health.message
    assert node.worker.alive  # training goes on
    monkeypatch.setattr(node.trainer, "save", real_save)  # space again: the next save writes
    assert _spin_until(executor, lambda: node.counts["steps_taken"] >= 2, 60.0)
    path = node.save()
    # this thread saves while the worker trains: the checkpoint holds the steps up to the save, maybe not one after
    assert path is not None and 2 <= load_checkpoint(path).step <= node.trainer.stats.steps
    assert node.checkpoint_error == "" and "No space" not in node.health().message


def test_the_checkpoint_period_counts_from_the_end_of_the_review(trainer_rig, monkeypatch):
    node, executor, _, tmp_path, _ = trainer_rig
    _fill(tmp_path / "replay.sqlite", [_window(i) for i in range(3)])
    assert _spin_until(executor, lambda: node.counts["steps_taken"] >= 1, 60.0), node.health().values
    reviewed = []

    def slow_review(candidate):
        time.sleep(0.5)  # a review on a loaded machine
        reviewed.append(time.monotonic())

    monkeypatch.setattr(node, "_review", slow_review)
    assert node.save() is not None and reviewed
    assert node._last_save >= reviewed[0]  # else a review longer than the period leaves no time to train


def test_only_candidates_not_worse_on_held_back_windows_are_served(trainer_rig):
    """A candidate that fits the windows better is served; a broken one (one bad batch's worth of damage) never
    reaches the serving directory, and after rollback_after rejections the learner restarts from the serving
    weights."""
    node, executor, diagnostics, tmp_path, stop_trainer = trainer_rig
    serving_dir = tmp_path / "checkpoints" / "serving"
    (_, start_file), = list_checkpoints(serving_dir)  # the starting weights, served before any candidate
    _fill(tmp_path / "replay.sqlite", [_window(i) for i in range(8)])  # seqs 4 and 8 held back
    assert _spin_until(executor, lambda: node.counts["steps_taken"] >= 6, 90.0), node.health().values
    node.stopping.set()
    node.worker.join(timeout=60.0)

    accepted = node._review(node.trainer.save(node.checkpoint_dir))
    assert accepted.verdict == "accepted" and accepted.held_back == 2, accepted
    (candidate,), (serving,) = accepted.candidate_score, accepted.serving_score  # the total: SMALL names no terms
    assert candidate < serving  # the static scene: flow pushed towards zero
    served = latest_checkpoint(serving_dir)
    extra = load_checkpoint(served).extra
    assert served != start_file and extra["verdict"] == "accepted" and extra["score_terms"] == ["total"]
    assert extra["candidate_score"] == [candidate]
    good = {k: v.clone() for k, v in node.trainer.model.state_dict().items()}

    with torch.no_grad():  # the damage one bad batch could do
        for p in node.trainer.model.parameters():
            p.add_(torch.randn_like(p))
    for attempt in range(node.config.promotion.rollback_after):
        rejected = node._review(node.trainer.save(node.checkpoint_dir))
        assert rejected.verdict == "rejected" and rejected.candidate_score[0] > rejected.serving_score[0], rejected
        assert latest_checkpoint(serving_dir) == served  # nothing new to serve
    assert rejected.reset_learner  # the learner is back on the serving weights
    assert all(torch.equal(v, good[k]) for k, v in node.trainer.model.state_dict().items())
    health = node.health()
    assert health.values["serving_checkpoint"] == served.name
    assert health.values["promotion.last_verdict"] == "rejected"
    assert health.values["promotion.rejected"] == str(node.config.promotion.rollback_after)
    assert health.values["promotion.learner_resets"] == "1"


def test_batches_keep_the_configured_share_of_source_domain_windows(ros_context, tmp_path):
    """replay.source_path / source_fraction: how much of the starting checkpoint's domain online training keeps."""
    _fill(tmp_path / "source.sqlite", [_window(100 + i, intensity=0.9) for i in range(4)])
    _fill(tmp_path / "replay.sqlite", [_window(i) for i in range(3)])
    config_file = tmp_path / "small.yaml"
    config_file.write_text(yaml.safe_dump({**SMALL, "replay": {"source_path": str(tmp_path / "source.sqlite"),
                                                               "source_fraction": 0.5}}))
    node = TrainerNode(context=ros_context, config_file=str(config_file), buffer_path=str(tmp_path / "replay.sqlite"),
                       checkpoint_dir=str(tmp_path / "checkpoints"), batch_size=4, min_windows=1,
                       checkpoint_period_s=3600.0, from_scratch=True)
    try:
        node.stopping.set()  # the worker samples too: count this test's batches alone
        node.worker.join(timeout=60.0)
        node.counts["source_windows"] = 0
        batches = [node._sample(node._open_buffer()) for _ in range(10)]
        source = sum(int(abs(w.input_points[0][0, 3] - 0.9) < 0.01) for b in batches for w in b)
        assert source == node.counts["source_windows"]
        assert 0.25 < source / sum(len(b) for b in batches) < 0.75
        # Without the forgetting check no old-rig window is held back: all four are drawn.
        assert len({w.stamp_ns for b in batches for w in b if abs(w.input_points[0][0, 3] - 0.9) < 0.01}) == 4
        assert all(len(b) <= 4 for b in batches)  # the live buffer has 3 windows: batches are never larger than 4
    finally:
        node.destroy_node()
    config_file.write_text(yaml.safe_dump({**SMALL, "replay": {"source_path": str(tmp_path / "missing.sqlite")}}))
    with pytest.raises(ValueError, match="source_path"):
        TrainerNode(context=ros_context, config_file=str(config_file), buffer_path=str(tmp_path / "replay.sqlite"),
                    checkpoint_dir=str(tmp_path / "c2"), from_scratch=True)


def test_the_old_rig_windows_of_the_forgetting_check_are_held_back_from_training(ros_context, tmp_path):
    """promotion.old_domain_windows: the review's old-rig windows are the source buffer's held-back ones (every
    held_back_every-th by insert order), and batches never draw them."""
    source = [_window(100 + i, intensity=0.9) for i in range(8)]  # seqs 1..8: 4 and 8 held back
    _fill(tmp_path / "source.sqlite", source)
    _fill(tmp_path / "replay.sqlite", [_window(i) for i in range(3)])
    config_file = tmp_path / "small.yaml"
    config_file.write_text(yaml.safe_dump({
        **SMALL, "replay": {"source_path": str(tmp_path / "source.sqlite"), "source_fraction": 0.9},
        "promotion": {"old_domain_windows": 2}}))
    node = TrainerNode(context=ros_context, config_file=str(config_file), buffer_path=str(tmp_path / "replay.sqlite"),
                       checkpoint_dir=str(tmp_path / "checkpoints"), batch_size=4, min_windows=1,
                       checkpoint_period_s=3600.0, from_scratch=True, start=False)
    try:
        held_back = {source[3].stamp_ns, source[7].stamp_ns}
        assert {w.stamp_ns for w in node.gate.old_domain} == held_back
        drawn = {w.stamp_ns for _ in range(20) for w in node._sample(node._open_buffer())}
        assert drawn & {w.stamp_ns for w in source} and not drawn & held_back
    finally:
        node.destroy_node()


def test_a_score_term_the_loss_does_not_compute_is_refused_at_start(ros_context, tmp_path):
    config_file = tmp_path / "small.yaml"
    config_file.write_text(yaml.safe_dump({**SMALL, "loss": {"rigidity_weight": 0.0},
                                           "promotion": {"score_terms": ["chamfer", "rigidity"]}}))
    with pytest.raises(ValueError, match=r"promotion.score_terms \['rigidity'\] are not terms of this loss"):
        TrainerNode(context=ros_context, config_file=str(config_file), buffer_path=str(tmp_path / "replay.sqlite"),
                    checkpoint_dir=str(tmp_path / "checkpoints"), from_scratch=True, start=False)
