"""Safe hot reload: which of the trainer's checkpoints the predictor may serve.

Online there is no ground truth to say whether a fine-tuned checkpoint is better than the one on the topics. The
trainer scores each candidate with the self-supervised loss on held-back windows (recent windows of the replay
buffer that it never trains on: every ``held_back_every``-th by insert order), together with the serving and the
starting checkpoint on the same windows, and serves it only when it is worse than neither (a chain of small steps,
each judged on other windows, must not drift away from where adaptation began). A score may have several loss
terms, each judged on its own: a candidate that buys a lower Chamfer term with a higher rigidity term is not
served (on adaptation runs the terms followed different groups of the ground-truth error, docs/online.md). Given
windows of the domain the starting checkpoint learned on (the old rig's), a candidate must also be not worse there
than the start: what adapting may forget is checked before it is published. A rejected candidate is never
published; after ``rollback_after`` rejections in a row the learner itself starts again from the serving weights,
so one bad batch cannot keep it off course. When a candidate is rejected the checkpoint served before the current
one is scored too, and if it turns out better than the current one on the newer held-back windows (not worse in
any term, better in one), serving rolls back to it.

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
Score = tuple[float, ...]  # one loss per judged term, lower is better
NOT_SCORED: Score = (math.nan,)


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


def not_worse_in_each(candidate: Score | float, bar: Score | float, *, tolerance: float) -> bool:
    """``not_worse`` for every term of two scores of the same terms (a plain float is a score of one term)."""
    candidate, bar = as_score(candidate), as_score(bar)
    if len(candidate) != len(bar):
        raise ValueError(f"scores of {len(candidate)} and {len(bar)} terms cannot be compared")
    return all(not_worse(candidate_score=c, serving_score=b, tolerance=tolerance) for c, b in zip(candidate, bar))


def as_score(value: Score | float) -> Score:
    return tuple(float(v) for v in value) if isinstance(value, (tuple, list)) else (float(value),)


@dataclass(frozen=True)
class Decision:
    """One review: the verdict (``VERDICTS``), the scores it rests on (``Score``s, ``NOT_SCORED`` where not
    scored), the number of held-back windows, and whether the learner must restart from the serving weights."""

    verdict: str
    candidate_score: Score
    serving_score: Score
    held_back: int
    reset_learner: bool = False
    previous_score: Score = NOT_SCORED
    start_score: Score = NOT_SCORED
    old_domain_score: Score = NOT_SCORED
    old_domain_start_score: Score = NOT_SCORED


class ServingGate:
    """Tracks the serving model state (and the one served before it) and decides on candidates.

    Args:
        config: the promotion settings.
        serving: the model state served now (the starting checkpoint's), with its id.
        start: the state adaptation began from, when it is not the serving one (a restarted trainer).
        old_domain: windows of the domain the starting checkpoint learned on, never trained on online; a candidate
            that passes on the held-back windows must also be not worse than the start on these (fewer than
            ``min_held_back``: unchecked).
    """

    def __init__(self, *, config: PromotionConfig, serving: ModelState, serving_id: str,
                 start: ModelState | None = None, old_domain: Sequence[Any] = ()) -> None:
        self.config = config
        self.serving, self.serving_id = _copy(serving), serving_id
        # Where adaptation began (a restarted trainer serves a later checkpoint); never changed in place: the
        # learner's weights are copied on acceptance.
        self.start = self.serving if start is None else _copy(start)
        self.old_domain = list(old_domain) if len(old_domain) >= config.min_held_back else []
        self._old_domain_start: Score | None = None  # the start's score there, scored once
        self._previous: tuple[dict[str, torch.Tensor], str] | None = None
        self.rejected_in_a_row = 0
        self.counts = {verdict: 0 for verdict in VERDICTS} | {"learner_resets": 0, "old_domain_rejections": 0}
        self.last: Decision | None = None

    def review(self, candidate: ModelState, candidate_id: str, windows: Sequence[Any],
               score: Callable[[Sequence[Any], Sequence[ModelState]], Sequence[Score | float]]) -> Decision:
        """Decide on ``candidate``: serve it, keep the serving one, or roll serving back.

        Args:
            candidate: the candidate's model state; candidate_id: its checkpoint id.
            windows: the held-back windows to score on.
            score: ``score(windows, states)`` -> one score per state on those windows (a ``Score``, or a float for
                one term; lower is better).
        """
        c = self.config
        if len(windows) < c.min_held_back:
            return self._record(Decision("waiting", NOT_SCORED, NOT_SCORED, len(windows)))
        at_start = self.serving is self.start
        # The start is scored apart only once serving has moved on from it.
        against_start = c.against_start and not at_start
        candidate_score, serving_score, *rest = map(as_score, score(
            windows, [candidate, self.serving] + ([self.start] if against_start else [])))
        start_score = rest[0] if rest else serving_score if at_start else NOT_SCORED
        bars = [serving_score] + rest
        old: dict[str, Score] = {}
        if all(not_worse_in_each(candidate_score, bar, tolerance=c.tolerance) for bar in bars):
            if self.old_domain:
                if self._old_domain_start is None:
                    self._old_domain_start = as_score(score(self.old_domain, [self.start])[0])
                old = {"old_domain_score": as_score(score(self.old_domain, [candidate])[0]),
                       "old_domain_start_score": self._old_domain_start}
            if not old or not_worse_in_each(old["old_domain_score"], old["old_domain_start_score"],
                                            tolerance=c.tolerance):
                self._previous = (self.serving, self.serving_id)
                self.serving, self.serving_id = _copy(candidate), candidate_id
                self.rejected_in_a_row = 0
                return self._record(Decision("accepted", candidate_score, serving_score, len(windows),
                                             start_score=start_score, **old))
            self.counts["old_domain_rejections"] += 1
        self.rejected_in_a_row += 1
        reset = c.rollback_after > 0 and self.rejected_in_a_row >= c.rollback_after
        if reset:
            self.rejected_in_a_row = 0
            self.counts["learner_resets"] += 1
        if self._previous is not None:
            previous_score = as_score(score(windows, [self._previous[0]])[0])
            if not_worse_in_each(previous_score, serving_score, tolerance=0.0) and \
                    not not_worse_in_each(serving_score, previous_score, tolerance=c.tolerance):
                self.serving, self.serving_id = self._previous
                self._previous = None
                return self._record(Decision("rolled_back", candidate_score, serving_score, len(windows),
                                             reset_learner=reset, previous_score=previous_score,
                                             start_score=start_score, **old))
        return self._record(Decision("rejected", candidate_score, serving_score, len(windows), reset_learner=reset,
                                     start_score=start_score, **old))

    def _record(self, decision: Decision) -> Decision:
        self.counts[decision.verdict] += 1
        self.last = decision
        return decision


def _copy(state: ModelState) -> dict[str, torch.Tensor]:
    """A detached copy: the learner's tensors change in place at every step."""
    return {k: v.detach().clone() for k, v in state.items()}
