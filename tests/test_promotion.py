"""Safe hot reload: the serving gate's decisions (hand-made scores), and the trainer's held-back score on real
windows telling a fitted candidate from a broken one."""

from __future__ import annotations

import math

import pytest
import torch

from selfsup_motion_ros.config import load_config
from selfsup_motion_ros.training.config import PromotionConfig
from selfsup_motion_ros.training.promotion import NOT_SCORED, ServingGate, is_held_back, not_worse, not_worse_in_each
from selfsup_motion_ros.training.trainer import Trainer
from tests.test_trainer import TINY, _window

pytestmark = pytest.mark.timeout(120)


def _state(loss: float) -> dict[str, torch.Tensor]:
    """A model state whose held-back loss is ``loss`` under ``_score``."""
    return {"loss": torch.tensor([loss], dtype=torch.float64)}


def _score(windows, states) -> list[float]:
    return [float(s["loss"][0]) for s in states]


def test_not_worse_by_hand():
    assert not_worse(candidate_score=1.0, serving_score=1.0, tolerance=0.0)
    assert not not_worse(candidate_score=1.01, serving_score=1.0, tolerance=0.0)
    assert not_worse(candidate_score=1.01, serving_score=1.0, tolerance=0.02)
    assert not not_worse(candidate_score=math.nan, serving_score=1.0, tolerance=0.5)
    assert not_worse(candidate_score=3.0, serving_score=math.inf, tolerance=0.0)


def test_held_back_windows_are_every_kth_by_insert_order():
    assert [s for s in range(1, 13) if is_held_back(s, 4)] == [4, 8, 12]


def test_gate_waits_serves_rejects_and_resets_the_learner():
    gate = ServingGate(config=PromotionConfig(min_held_back=2, rollback_after=2), serving=_state(1.0),
                       serving_id="start")
    assert gate.review(_state(0.5), "c1", ["w"], _score).verdict == "waiting"  # one held-back window: too few
    assert gate.serving_id == "start"
    accepted = gate.review(_state(0.9), "c2", ["w", "w"], _score)
    assert (accepted.verdict, accepted.candidate_score, accepted.serving_score) == ("accepted", (0.9,), (1.0,))
    assert gate.serving_id == "c2"
    first = gate.review(_state(2.0), "c3", ["w", "w"], _score)
    assert first.verdict == "rejected" and not first.reset_learner and gate.serving_id == "c2"
    second = gate.review(_state(5.0), "c4", ["w", "w"], _score)
    assert second.verdict == "rejected" and second.reset_learner  # two in a row
    assert float(gate.serving["loss"][0]) == pytest.approx(0.9)
    assert gate.counts == {"accepted": 1, "rejected": 2, "rolled_back": 0, "waiting": 1, "learner_resets": 1,
                           "old_domain_rejections": 0}


def test_gate_rolls_back_when_the_serving_one_turns_out_worse_than_its_predecessor():
    """Scores depend on the windows: on newer held-back windows the checkpoint served before is the better one."""
    quality = {"start": 1.0, "c1": 0.8}

    def score(windows, states):
        # Window "new" reveals c1 as worse than the start (a fluke of the older windows).
        return [s["loss"][0].item() * (3.0 if windows[0] == "new" and s["id"] == 1 else 1.0) for s in states]

    start = {"loss": torch.tensor([quality["start"]]), "id": torch.tensor(0)}
    c1 = {"loss": torch.tensor([quality["c1"]]), "id": torch.tensor(1)}
    gate = ServingGate(config=PromotionConfig(), serving=start, serving_id="start")
    assert gate.review(c1, "c1", ["old", "old"], score).verdict == "accepted"
    c2 = {"loss": torch.tensor([3.0]), "id": torch.tensor(2)}
    back = gate.review(c2, "c2", ["new", "new"], score)
    assert back.verdict == "rolled_back" and gate.serving_id == "start"
    assert back.serving_score == pytest.approx((2.4,)) and back.previous_score == pytest.approx((1.0,))


def test_the_gate_keeps_its_own_copy_of_the_serving_weights():
    state = _state(1.0)
    gate = ServingGate(config=PromotionConfig(), serving=state, serving_id="start")
    state["loss"].add_(5.0)  # the learner's tensors change in place at every step
    assert float(gate.serving["loss"][0]) == 1.0


@pytest.mark.parametrize("key,value", [("held_back_every", 1), ("held_back_windows", 0), ("tolerance", -0.1),
                                       ("min_held_back", 9)])
def test_bad_promotion_settings_name_the_key(key, value):
    with pytest.raises(ValueError, match=key):
        PromotionConfig(**{key: value})


def test_trainer_scores_a_fitted_candidate_better_and_a_broken_one_worse():
    trainer = Trainer(load_config(overrides=TINY))
    start = {k: v.clone() for k, v in trainer.model.state_dict().items()}
    for _ in range(12):
        trainer.step([_window(0), _window(1)])
    fitted = {k: v.clone() for k, v in trainer.model.state_dict().items()}
    torch.manual_seed(0)
    broken = {k: v + 0.5 * torch.randn_like(v) if v.is_floating_point() and "running" not in k else v
              for k, v in fitted.items()}
    poisoned = {k: torch.full_like(v, math.nan) if v.is_floating_point() else v for k, v in fitted.items()}
    held_back = [_window(7), _window(8)]  # windows the steps never saw
    (s_start,), (s_fitted,), (s_broken,), (s_poisoned,) = trainer.score(held_back, [start, fitted, broken, poisoned])
    assert s_fitted < s_start < s_broken < s_poisoned == math.inf, (s_fitted, s_start, s_broken, s_poisoned)
    # Deterministic: the same weights score the same on the same windows, and scoring leaves training alone.
    assert trainer.score(held_back, [fitted]) == [(s_fitted,)]
    assert trainer.score(held_back, [poisoned], terms=["chamfer", "static"]) == [(math.inf, math.inf)]
    assert all(torch.equal(v, fitted[k]) for k, v in trainer.model.state_dict().items())
    gate = ServingGate(config=PromotionConfig(), serving=start, serving_id="start")
    assert gate.review(fitted, "fitted", held_back, trainer.score).verdict == "accepted"
    assert gate.review(broken, "broken", held_back, trainer.score).verdict == "rejected"
    assert gate.serving_id == "fitted"


def test_a_chain_of_small_steps_cannot_drift_past_the_start():
    """Each candidate beats the serving one on the windows of its own review, but on the newest windows it is worse
    than the checkpoint adaptation started from: it is not served (against_start), unless that check is off; and
    as the serving one is worse than the start there too, serving goes back to the start."""
    def score(windows, states):
        # On window set k, candidate k scores 1.0 and the serving one 1.1; the start always scores 1.05.
        k = windows[0]
        return [1.05 if s["id"].item() == 0 else 1.0 if s["id"].item() == k else 1.1 for s in states]

    for against_start, verdicts, served in ((True, ["accepted", "rolled_back"], "start"),
                                            (False, ["accepted", "accepted"], "c2")):
        gate = ServingGate(config=PromotionConfig(against_start=against_start), serving={"id": torch.tensor(0)},
                           serving_id="start")
        first = gate.review({"id": torch.tensor(1)}, "c1", [1, 1], score)
        assert first.start_score == first.serving_score == (1.05,)  # serving is the start: scored once
        second = gate.review({"id": torch.tensor(2)}, "c2", [3, 3], score)  # scores 1.1 here: worse than the start
        assert [first.verdict, second.verdict] == verdicts and gate.serving_id == served


def test_the_score_is_the_named_loss_terms_in_their_order():
    trainer = Trainer(load_config(overrides=TINY))
    state = {k: v.clone() for k, v in trainer.model.state_dict().items()}
    windows = [_window(7), _window(8)]
    (chamfer,), = trainer.score(windows, [state], terms=["chamfer"])
    (static, chamfer_again), = trainer.score(windows, [state], terms=["static", "chamfer"])
    (total,), = trainer.score(windows, [state])
    assert chamfer == chamfer_again and 0 < chamfer < chamfer + static <= total + 1e-6
    # Every term the config computes can be named, and their weighted sum is the total.
    (values,) = trainer.score(windows, [state], terms=trainer.loss_terms)
    weights = trainer._self_supervised.term_weights
    assert "rigidity" in weights
    assert sum(weights[t] * v for t, v in zip(trainer.loss_terms, values)) == pytest.approx(total, rel=1e-5)
    with pytest.raises(ValueError, match="not terms of this loss"):
        trainer.score(windows, [state], terms=["chamfr"])


def test_each_term_is_judged_on_its_own():
    """A candidate lower in one term and higher in another is not served: on an adaptation run the Chamfer term
    followed the moving cells' error and the rigidity term the static cells' (docs/online.md)."""
    def score(windows, states):
        return [tuple(s["terms"].tolist()) for s in states]

    def state(*terms):
        return {"terms": torch.tensor(terms, dtype=torch.float64)}

    gate = ServingGate(config=PromotionConfig(), serving=state(4.0, 0.30), serving_id="start")
    traded = gate.review(state(3.0, 0.31), "c1", ["w", "w"], score)  # far lower Chamfer, slightly worse rigidity
    assert traded.verdict == "rejected" and gate.serving_id == "start"
    assert traded.candidate_score == pytest.approx((3.0, 0.31)) and traded.serving_score == pytest.approx((4.0, 0.3))
    assert gate.review(state(3.9, 0.30), "c2", ["w", "w"], score).verdict == "accepted"
    with pytest.raises(ValueError, match="scores of 2 and 1 terms"):
        not_worse_in_each((1.0, 2.0), 1.0, tolerance=0.0)
    assert not_worse_in_each((1.0, 2.0), (1.0, 2.1), tolerance=0.0)
    assert not not_worse_in_each((1.0, math.inf), (1.0, 2.1), tolerance=0.5)


def test_a_candidate_that_forgets_the_old_rig_is_not_served():
    """Better on the new rig's held-back windows, worse than the start on the old rig's: rejected and counted;
    not worse there: served; without old-rig windows the check is off."""
    def score(windows, states):
        return [float(s[windows[0]]) for s in states]

    def state(new: float, old: float):
        return {"new": torch.tensor(new, dtype=torch.float64), "old": torch.tensor(old, dtype=torch.float64)}

    gate = ServingGate(config=PromotionConfig(), serving=state(1.0, 1.0), serving_id="start",
                       old_domain=["old", "old"])
    forgets = gate.review(state(0.8, 1.2), "c1", ["new", "new"], score)
    assert forgets.verdict == "rejected" and gate.serving_id == "start"
    assert (forgets.old_domain_score, forgets.old_domain_start_score) == ((1.2,), (1.0,))
    assert gate.counts["old_domain_rejections"] == 1
    keeps = gate.review(state(0.8, 0.99), "c2", ["new", "new"], score)
    assert keeps.verdict == "accepted" and gate.serving_id == "c2"
    gate = ServingGate(config=PromotionConfig(), serving=state(0.8, 0.99), serving_id="c2")
    unchecked = gate.review(state(0.7, 9.0), "c3", ["new", "new"], score)
    assert unchecked.verdict == "accepted" and unchecked.old_domain_score is NOT_SCORED
