"""Trainer node: samples the replay buffer, fine-tunes MotionNet incrementally, writes versioned checkpoints and
decides which of them may be served.

Training runs in a worker thread; a step whose loss is NaN or explodes is skipped, counted and reported (never
written into a checkpoint). Checkpoints are atomic and versioned. Each one is a candidate: scored against the serving
checkpoint on held-back windows of the replay buffer (``training/promotion.py``), it is written to the serving
directory, which the predictor watches, only when it is not worse. On shutdown a final checkpoint is written (and
reviewed) when steps were taken since the last one.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from selfsup_motion_ros.core.checks import InputError
from selfsup_motion_ros.core.config import to_dict
from selfsup_motion_ros.core.health import OK, WARN, RateMeter
from selfsup_motion_ros.labels.window import LabelledWindow
from selfsup_motion_ros.nodes.settings import TrainerSettings
from selfsup_motion_ros.nodes.worker_node import WorkerNode
from selfsup_motion_ros.training.checkpoint import (Checkpoint, list_checkpoints, load_checkpoint,
                                                   load_newest_readable, save_checkpoint)
from selfsup_motion_ros.training.promotion import NOT_SCORED, Decision, ServingGate
from selfsup_motion_ros.training.replay_buffer import ReplayBuffer
from selfsup_motion_ros.training.run import fine_tuning_config
from selfsup_motion_ros.training.trainer import Trainer


class TrainerNode(WorkerNode):
    """Fine-tunes on windows sampled (uniform + recency weighted) from the replay buffer."""

    NAME = "trainer"
    SETTINGS = TrainerSettings
    STALL_SETTING = None
    JOIN_TIMEOUT_S = 60.0

    def config_overrides(self) -> dict:
        s = self.settings
        train = {"batch_size": s.batch_size, "freeze_norm_stats": s.freeze_norm_stats}
        train |= {"lr": s.lr} if s.lr > 0 else {}
        train |= {"anchor_decay": s.anchor_decay} if s.anchor_decay > 0 else {}
        return {"train": train}

    def setup(self) -> None:
        s = self.settings
        self.checkpoint_dir = Path(s.checkpoint_dir)
        self.counts = {"steps_taken": 0, "checkpoints": 0, "bad_windows": 0, "bad_batches": 0,
                       "checkpoint_fallbacks": 0, "checkpoint_write_errors": 0, "source_windows": 0}
        self.checkpoint_error = ""
        start, resume = self._starting_checkpoint()
        self.config = fine_tuning_config(self.config, start_config=start.config if start is not None else None,
                                         registration_scale=s.registration_scale, state_scale=s.state_scale)
        self.trainer = Trainer(self.config, state_head_trained=start is not None)
        if self.config.promotion.enabled:
            self.trainer.check_terms(self.config.promotion.score_terms, what="trainer: promotion.score_terms")
        # Where adaptation began, also after a restart (which resumes the newest checkpoint): the anchor's weights
        # and the review's start.
        self._initial = load_checkpoint(s.init_checkpoint).model_state if resume and s.init_checkpoint and (
            self.config.train.anchor_decay > 0 or self.config.promotion.enabled) else None
        if start is not None:
            self.trainer.load(start, weights_only=not resume)
            if self._initial is not None:
                self.trainer.set_anchor(self._initial)
            self.get_logger().info(f"{'resuming' if resume else 'fine-tuning from'} {start.path} at step "
                                   f"{self.trainer.stats.steps}")
        else:
            self.get_logger().info("training from scratch (from_scratch is set)")
        self.buffer_path = s.buffer_path or self.config.replay.path
        self._buffer: ReplayBuffer | None = None
        source = self.config.replay.source_path
        if source and not Path(source).is_file():
            raise ValueError(f"trainer: replay.source_path {source} is not a replay buffer file")
        self._source = ReplayBuffer(source, readonly=True) if source else None
        promotion = self.config.promotion
        # The forgetting check's windows: held back from the old rig's windows as from the live ones.
        old_domain = self._decode(self._source.newest_held_back(
            promotion.old_domain_windows, every=promotion.held_back_every)) \
            if self._source is not None and promotion.enabled and promotion.old_domain_windows else []
        if promotion.enabled and promotion.old_domain_windows:
            if len(old_domain) >= promotion.min_held_back:
                self.get_logger().info(f"forgetting check on {len(old_domain)} held-back windows of {source}")
            else:
                self.get_logger().warning(
                    f"promotion.old_domain_windows is {promotion.old_domain_windows} but "
                    f"{len(old_domain)} held-back old-rig windows are there (replay.source_path "
                    f"{source or 'unset'}): candidates are not checked for forgetting")
        self.serving_dir = Path(s.serving_dir) if s.serving_dir else self.checkpoint_dir / "serving"
        self.serving_file = ""
        self.gate = self._serving_gate(old_domain)
        self._rng = np.random.default_rng(self.config.train.seed)
        self._steps_at_save = self.trainer.stats.steps
        self._last_save = time.monotonic()
        self.step_rate = RateMeter(window_s=30.0)
        self.last_checkpoint = ""

    def ready_message(self) -> str:
        return f"training on {self.buffer_path} into {self.checkpoint_dir}"

    def _starting_checkpoint(self) -> tuple[Checkpoint | None, bool]:
        """(checkpoint, resume): the newest readable one of ``checkpoint_dir`` to resume (a damaged newest file
        falls back to the one before, counted), else ``init_checkpoint``'s weights, else None with from_scratch.

        Raises:
            ValueError: nothing to start from and from_scratch is not set.
        """
        s = self.settings
        if list_checkpoints(self.checkpoint_dir):
            checkpoint, unreadable = load_newest_readable(self.checkpoint_dir)
            for line in unreadable:
                self.counts["checkpoint_fallbacks"] += 1
                self.get_logger().warning(f"skipping an unreadable checkpoint: {line}")
            return checkpoint, True
        if s.init_checkpoint:
            return load_checkpoint(s.init_checkpoint), False
        if s.from_scratch:
            return None, False
        raise ValueError(f"trainer: no checkpoint in {self.checkpoint_dir} and no init_checkpoint; set "
                         f"from_scratch:=true to train a new model")

    def _serving_gate(self, old_domain: list[LabelledWindow]) -> ServingGate:
        """The gate, serving the newest readable checkpoint of ``serving_dir`` (a restarted trainer keeps what was
        served), else the starting weights, which are written there first so that the predictor has a model."""
        if list_checkpoints(self.serving_dir):
            serving, _ = load_newest_readable(self.serving_dir)
            self.serving_file = serving.path.name
            return ServingGate(config=self.config.promotion, serving=serving.model_state, serving_id=self.serving_file,
                               start=self._initial, old_domain=old_domain)
        state = self.trainer.model.state_dict()
        gate = ServingGate(config=self.config.promotion, serving=state, serving_id="start", old_domain=old_domain)
        self._write_serving(state, extra={"verdict": "start"})
        return gate

    def _write_serving(self, state: dict, *, extra: dict) -> None:
        path = save_checkpoint(self.serving_dir, model_state=state, config=to_dict(self.config),
                               step=self.trainer.stats.steps, extra=extra, keep_last=self.config.promotion.keep_served)
        self.serving_file = path.name

    def _open_buffer(self) -> ReplayBuffer | None:
        """The replay buffer, once the labeler has created it."""
        if self._buffer is None and Path(self.buffer_path).is_file():
            self._buffer = ReplayBuffer(self.buffer_path, readonly=True)
        return self._buffer

    def _sample(self, buffer: ReplayBuffer) -> list[LabelledWindow]:
        """A batch: each window from the source-domain buffer with probability ``replay.source_fraction``, else from
        the live buffer (uniform + recency weighted, never a held-back window)."""
        replay = self.config.replay
        held_back = self.config.promotion.held_back_every if self.config.promotion.enabled else 0
        available = len(buffer) - (buffer.count_held_back(held_back) if held_back else 0)
        if available < 1:
            return []
        from_source = int(self._rng.binomial(self.settings.batch_size, replay.source_fraction)) \
            if self._source is not None else 0
        live = min(self.settings.batch_size - from_source, available)
        items = buffer.sample(live, rng=self._rng, recency_fraction=replay.recency_fraction,
                              half_life_windows=replay.half_life_windows, held_back_every=held_back) if live else []
        if from_source:
            items += self._source.sample(from_source, rng=self._rng, replace=True,
                                         held_back_every=held_back if self.gate.old_domain else 0)
            self.counts["source_windows"] += from_source
        return self._decode(items)

    def _decode(self, items: list) -> list[LabelledWindow]:
        windows = []
        for item in items:
            try:
                windows.append(LabelledWindow.from_bytes(item.payload))
            except InputError as err:
                self.counts["bad_windows"] += 1
                self.get_logger().warning(f"window {item.meta.window_id} unreadable: {err}")
        return windows

    def work(self) -> None:
        while not self.stopping.is_set():
            s = self.settings  # live settings may change between steps
            buffer = self._open_buffer()
            if buffer is None or len(buffer) < s.min_windows:
                self.stopping.wait(0.5)
                continue
            started = time.monotonic()
            windows = self._sample(buffer)
            if windows:
                self._step(windows)
            if time.monotonic() - self._last_save >= s.checkpoint_period_s:
                self.save()
            if s.max_steps_per_s > 0:
                self.stopping.wait(max(0.0, 1.0 / s.max_steps_per_s - (time.monotonic() - started)))

    def _step(self, windows: list[LabelledWindow]) -> None:
        """One training step; a batch the model cannot take (e.g. a window with non-finite points) is skipped and
        counted rather than ending the worker."""
        try:
            result = self.trainer.step(windows)
        except InputError as err:
            self.counts["bad_batches"] += 1
            self.get_logger().warning(f"batch skipped: {err}")
            return
        if result.skipped:
            self.get_logger().warning(f"step skipped ({result.skipped}): losses {result.losses}")
        else:
            self.counts["steps_taken"] += 1
            self.step_rate.tick()

    def save(self) -> Path | None:
        """Write a checkpoint if steps were taken since the last one, and review it. A write that fails (a full
        disk) is counted and retried at the next save; training goes on. The checkpoint period counts from the end
        of this: on a loaded machine a review outlasted the period, and the learner got one step between reviews
        (48 steps in the 8 minutes of a demo)."""
        try:
            return self._save_and_review()
        finally:
            self._last_save = time.monotonic()

    def _save_and_review(self) -> Path | None:
        if self.trainer.stats.steps == self._steps_at_save:
            return None
        try:
            path = self.trainer.save(self.checkpoint_dir)
        except (OSError, RuntimeError) as err:  # torch.save reports a failed write as RuntimeError
            self.counts["checkpoint_write_errors"] += 1
            self.checkpoint_error = f"{type(err).__name__}: {err}"
            self.get_logger().warning(f"checkpoint not written ({self.checkpoint_error}); retried at the next save")
            return None
        self.checkpoint_error = ""
        self._steps_at_save = self.trainer.stats.steps
        self.counts["checkpoints"] += 1
        self.last_checkpoint = str(path)
        self.get_logger().info(f"checkpoint {path.name} after {self.trainer.stats.steps} steps")
        self._review(path)
        return path

    def _review(self, candidate: Path) -> Decision | None:
        """Serve ``candidate`` if it is not worse than the serving checkpoint on the held-back windows (or, with
        promotion off, unchecked); roll serving back, or the learner, as the gate decides."""
        promotion = self.config.promotion
        state = self.trainer.model.state_dict()
        if not promotion.enabled:
            self._write_serving(state, extra={"verdict": "unchecked", "candidate": candidate.name})
            return None
        buffer = self._open_buffer()
        items = buffer.newest_held_back(promotion.held_back_windows, every=promotion.held_back_every) \
            if buffer is not None else []
        decision = self.gate.review(state, candidate.name, self._decode(items),
                                    lambda windows, states: self.trainer.score(windows, states,
                                                                               terms=promotion.judged_terms))
        if decision.verdict in ("accepted", "rolled_back"):
            self._write_serving(self.gate.serving, extra={
                "verdict": decision.verdict, "candidate": candidate.name, "held_back": decision.held_back,
                "score_terms": list(promotion.judged_terms),
                **{name: _plain(getattr(decision, name)) for name in (
                    "candidate_score", "serving_score", "old_domain_score", "old_domain_start_score")}})
        if decision.reset_learner:
            # The serving weights, with fresh moments: the ones that led here are the learner's problem.
            self.trainer.model.load_state_dict(self.gate.serving)
            self.trainer.optimizer.state.clear()
        self.get_logger().info(
            f"{candidate.name}: {decision.verdict} (held-back {self._score_names} "
            f"{_score_text(decision.candidate_score, 4)} vs serving {_score_text(decision.serving_score, 4)} on "
            f"{decision.held_back} windows"
            + (f"; old rig {_score_text(decision.old_domain_score, 4)} vs start "
               f"{_score_text(decision.old_domain_start_score, 4)} on {len(self.gate.old_domain)} windows"
               if decision.old_domain_score is not NOT_SCORED else "")
            + f"); serving {self.serving_file}"
            + ("; the learner restarts from the serving weights" if decision.reset_learner else ""))
        return decision

    @property
    def _score_names(self) -> str:
        return " / ".join(self.config.promotion.judged_terms)

    def health_values(self) -> dict[str, str]:
        stats = self.trainer.stats
        values = {
            "steps": str(stats.steps),
            "step_rate_hz": f"{self.step_rate.rate_hz():.3f}",
            "last_checkpoint": Path(self.last_checkpoint).name,
            **{f"loss.{k}": f"{v:.5f}" for k, v in stats.last_losses.items()},
            **{f"skipped.{k}": str(v) for k, v in stats.skipped.items()},
            **{k: str(v) for k, v in self.counts.items()},
            "serving_checkpoint": self.serving_file,
            **{f"promotion.{k}": str(v) for k, v in self.gate.counts.items()},
            "promotion.old_domain_windows": str(len(self.gate.old_domain)),
        }
        if self.gate.last is not None:
            last = self.gate.last
            values.update({"promotion.last_verdict": last.verdict, "promotion.score_terms": self._score_names,
                           "promotion.candidate_score": _score_text(last.candidate_score, 5),
                           "promotion.serving_score": _score_text(last.serving_score, 5),
                           "promotion.held_back_windows": str(last.held_back)})
            if last.old_domain_score is not NOT_SCORED:
                values.update({"promotion.old_domain_score": _score_text(last.old_domain_score, 5),
                               "promotion.old_domain_start_score": _score_text(last.old_domain_start_score, 5)})
        if self._buffer is not None:
            fill = self._buffer.stats()
            values.update(buffer_windows=str(fill.count), buffer_fill=f"{max(fill.fill_windows, fill.fill_bytes):.3f}")
        return values

    def health_state(self) -> tuple[int, str | None]:
        if self.checkpoint_error:
            return WARN, f"checkpoint not written ({self.checkpoint_error})"
        if self.trainer.stats.skipped or self.counts["bad_batches"] or self.counts["bad_windows"] or \
                self.counts["checkpoint_fallbacks"]:
            return WARN, "skipped steps"
        return OK, None

    def close(self) -> None:
        """Write the final checkpoint (reviewed like any other) and close the buffers."""
        self.save()
        for buffer in (self._buffer, self._source):
            if buffer is not None:
                buffer.close()


def _plain(score: tuple[float, ...]) -> list[float | None]:
    """A score as a checkpoint stores it: a value that is not finite (a broken or an unscored one) as None."""
    return [v if math.isfinite(v) else None for v in score]


def _score_text(score: tuple[float, ...], digits: int) -> str:
    """A score's terms as "3.9360 / 0.3247" (the order of ``promotion.score_terms``)."""
    return " / ".join(f"{v:.{digits}f}" for v in score)


def main(args: list[str] | None = None) -> None:
    TrainerNode.main(args)


if __name__ == "__main__":
    main()
