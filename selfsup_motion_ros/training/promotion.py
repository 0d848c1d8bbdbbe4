"""Safe hot reload: which of the trainer's checkpoints the predictor may serve.

Online there is no ground truth to say whether a fine-tuned checkpoint is better than the one on the topics. The
trainer scores each candidate with the self-supervised loss on held-back windows (recent windows of the replay
buffer that it never trains on: every ``held_back_every``-th by insert order), together with the serving and the
starting checkpoint on the same windows, and serves it only when it is worse than neither (a chain of small steps,
each judged on other windows, must not drift away from where adaptation began). A rejected candidate is never
published; after ``rollback_after`` rejections in a row the learner itself starts again from the serving weights,
so one bad batch cannot keep it off course. When a candidate is rejected the checkpoint served before the current
one is scored too, and if the current one turns out worse than it on the newer held-back windows, serving rolls
back to it.

``ServingGate`` is the pure bookkeeping (no files, no ROS): the trainer node gives it model states and a scoring
function and writes what it serves.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import torch

from selfsup_motion_ros.training.config import PromotionConfig

VERDICTS = ("accepted", "rejected", "rolled_back", "waiting")
ModelState = Mapping[str, torch.Tensor]



def is_held_back(seq: int, every: int) -> bool:
    """Whether the replay buffer's window ``seq`` is held back from training (every ``every``-th by insert order)."""
    return seq % every == 0


def not_worse(*, candidate_score: float, serving_score: float, tolerance: float) -> bool:
    """True when a finite ``candidate_score`` is at most ``serving_score`` x (1 + ``tolerance``) (losses: lower is
    better). A non-finite candidate is always worse; a non-finite serving score loses to any finite candidate."""
    if not math.isfinite(candidate_score):
        return False
    if not math.isfinite(serving_score):
        return True
    return candidate_score <= serving_score + tolerance * abs(serving_score)


@dataclass(frozen=True)
class Decision:
    """One review: the verdict (``VERDICTS``), the scores it rests on (NaN where not scored), the number of
    held-back windows, and whether the learner must restart from the serving weights."""

    verdict: str
    candidate_score: float
    serving_score: float
    held_back: int
    reset_learner: bool = False
    previous_score: float = float("nan")
    start_score: float = float("nan")


class ServingGate:
    """Tracks the serving model state (and the one served before it) and decides on candidates.

    Args:
        config: the promotion settings.
        serving: the model state served now (the starting checkpoint's), with its id.
    """

    def __init__(self, *, config: PromotionConfig, serving: ModelState, serving_id: str) -> None:
        self.config = config
        self.serving, self.serving_id = _copy(serving), serving_id
        self.start = self.serving  # never changed in place: the learner's weights are copied on acceptance
        self._previous: tuple[dict[str, torch.Tensor], str] | None = None
        self.rejected_in_a_row = 0
        self.counts = {verdict: 0 for verdict in VERDICTS} | {"learner_resets": 0}
        self.last: Decision | None = None

    def review(self, candidate: ModelState, candidate_id: str, windows: Sequence[Any],
               score: Callable[[Sequence[Any], Sequence[ModelState]], list[float]]) -> Decision:
        """Decide on ``candidate``: serve it, keep the serving one, or roll serving back.

        Args:
            candidate: the candidate's model state; candidate_id: its checkpoint id.
            windows: the held-back windows to score on.
            score: ``score(windows, states)`` -> one loss per state on those windows (lower is better).
        """
        c = self.config
        if len(windows) < c.min_held_back:
            return self._record(Decision("waiting", float("nan"), float("nan"), len(windows)))
        at_start = self.serving is self.start
        # The start is scored apart only once serving has moved on from it.
        against_start = c.against_start and not at_start
        candidate_score, serving_score, *rest = score(
            windows, [candidate, self.serving] + ([self.start] if against_start else []))
        start_score = rest[0] if rest else serving_score if at_start else float("nan")
        bars = [serving_score] + rest
        if all(not_worse(candidate_score=candidate_score, serving_score=bar, tolerance=c.tolerance) for bar in bars):
            self._previous = (self.serving, self.serving_id)
            self.serving, self.serving_id = _copy(candidate), candidate_id
            self.rejected_in_a_row = 0
            return self._record(Decision("accepted", candidate_score, serving_score, len(windows),
                                         start_score=start_score))
        self.rejected_in_a_row += 1
        reset = c.rollback_after > 0 and self.rejected_in_a_row >= c.rollback_after
        if reset:
            self.rejected_in_a_row = 0
            self.counts["learner_resets"] += 1
        if self._previous is not None:
            (previous_score,) = score(windows, [self._previous[0]])
            if not not_worse(candidate_score=serving_score, serving_score=previous_score, tolerance=c.tolerance):
                self.serving, self.serving_id = self._previous
                self._previous = None
                return self._record(Decision("rolled_back", candidate_score, serving_score, len(windows),
                                             reset_learner=reset, previous_score=previous_score,
                                             start_score=start_score))
        return self._record(Decision("rejected", candidate_score, serving_score, len(windows), reset_learner=reset,
                                     start_score=start_score))

    def _record(self, decision: Decision) -> Decision:
        self.counts[decision.verdict] += 1
        self.last = decision
        return decision


def _copy(state: ModelState) -> dict[str, torch.Tensor]:
    """A detached copy: the learner's tensors change in place at every step."""
    return {k: v.detach().clone() for k, v in state.items()}
