"""Where the self-supervised signal is lost: the loss's own optimum, with no network in the way.

A free flow field, one displacement per BEV cell and horizon, is fitted by Adam to the self-supervised loss of a batch
of prepared windows, and its error against the ground truth is measured with the evaluation's groups (static, slow,
fast). Started at zero flow it shows what the loss can pull a prediction to from where training starts; started at
the true motion it shows whether the true motion is a minimum of the loss at all. If the fitted field stays far from
the truth on a group, no network or budget learns that group from this loss: the loss, not the training, loses it.

``probe_network`` asks the next question with the network in the loop: trained on the same few windows for a few
hundred steps (overfitting them on purpose), with the config's crops and augmentation, how close does it get? A
network that cannot fit 8 windows under an augmentation will not learn from 3,000 windows under it either.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from selfsup_motion_ros.config import Config
from selfsup_motion_ros.model.losses import SelfSupervisedLoss
from selfsup_motion_ros.model.metrics import GROUPS, MotionMetrics
from selfsup_motion_ros.training.batches import sample_batch
from selfsup_motion_ros.training.samples import TrainingSample

STARTS = ("zero", "truth")


@dataclass
class FreeFlowFit:
    """A fitted free flow field.

    Attributes:
        flow: (B, K, 2, H, W) displacement [m] per cell at the loss's horizons, after the last step.
        losses: the loss terms (floats) before the first step and after the last.
    """

    flow: torch.Tensor
    losses: tuple[dict[str, float], dict[str, float]]


def fit_free_flow(loss: SelfSupervisedLoss, batch, *, init: torch.Tensor, steps: int = 300,
                  lr: float = 0.05) -> FreeFlowFit:
    """Fit a free (B, K, 2, H, W) flow field, started at ``init``, to ``loss`` on ``batch`` (a ``LossBatch``).

    Args:
        steps: Adam steps (>= 1). lr: Adam learning rate [m per step, roughly].
    """
    if steps < 1 or not lr > 0:
        raise ValueError(f"fit_free_flow needs steps >= 1 and lr > 0, got steps={steps}, lr={lr}")
    flow = init.detach().clone().float().requires_grad_(True)
    optimizer = torch.optim.Adam([flow], lr=lr)
    first = None
    for _ in range(steps):
        terms = loss(flow, batch)
        if first is None:
            first = {k: float(v.detach()) for k, v in terms.items()}
        optimizer.zero_grad(set_to_none=True)
        terms["total"].backward()
        optimizer.step()
    with torch.no_grad():
        last = {k: float(v) for k, v in loss(flow, batch).items()}
    return FreeFlowFit(flow.detach(), (first, last))


def probe_loss(samples: Sequence[TrainingSample], config: Config, *, start: str = "zero", steps: int = 300,
               lr: float = 0.05) -> dict[str, object]:
    """Fit a free flow field to the configured self-supervised loss of ``samples`` (full grid, no augmentation) and
    measure it and zero flow against the ground truth at 1.0 s.

    Returns:
        ``{"loss": (before, after) terms, "fit": {group: mean error [m]}, "zero": {group: ...},
        "cells": {group: count}}``.
    """
    if start not in STARTS:
        raise ValueError(f"start must be one of {STARTS}, got {start!r}")
    if not samples:
        raise ValueError("probe_loss needs at least one sample")
    config = dataclasses.replace(config, train=dataclasses.replace(config.train, crop_cells=0, augment=False,
                                                                   mode="self_supervised"))
    horizons = tuple(config.model.horizons_s)
    loss = SelfSupervisedLoss(config.loss, horizons_s=horizons)
    batch = sample_batch(samples, config, horizons_s=horizons, rng=np.random.default_rng(0), device="cpu").loss
    gt = torch.from_numpy(np.stack([np.moveaxis(s.gt_grids(config.grid, horizons)[0], -1, 1)
                                    for s in samples]))  # (B, K, 2, H, W)
    fit = fit_free_flow(loss, batch, init=gt if start == "truth" else torch.zeros_like(gt), steps=steps, lr=lr)
    out: dict[str, object] = {"loss": fit.losses}
    out.update(_measure(fit.flow, samples, config))
    return out


def _measure(flow: torch.Tensor, samples: Sequence[TrainingSample], config: Config) -> dict[str, dict]:
    """``{"fit": {group: mean error}, "zero": {...}, "cells": {group: count}}`` of a (B, K, 2, H, W) flow at 1.0 s
    against the samples' ground truth on the config's grid."""
    horizons = tuple(config.model.horizons_s)
    metrics = {name: MotionMetrics(horizons_s=(1.0,)) for name in ("fit", "zero")}
    for b, s in enumerate(samples):
        displacement, valid, _ = s.gt_grids(config.grid, horizons)
        gt = np.moveaxis(displacement, -1, 1)  # (K, 2, H, W)
        for name, pred in (("fit", flow[b].numpy()), ("zero", np.zeros_like(gt))):
            metrics[name].update(pred=pred, pred_horizons_s=horizons, gt=gt, gt_horizons_s=horizons,
                                 occupied=valid, valid=valid)
    computed = {name: m.compute() for name, m in metrics.items()}
    out: dict[str, dict] = {name: {g: c[f"{g}/mean_1.0s"] for g in GROUPS} for name, c in computed.items()}
    out["cells"] = {g: int(computed["fit"][f"{g}/cells"]) for g in GROUPS}
    return out


def probe_network(samples: Sequence[TrainingSample], config: Config, *, steps: int = 120) -> dict[str, object]:
    """Train a fresh network of ``config`` on ``samples`` alone for ``steps`` steps (every step the whole set,
    newly cropped and augmented as ``config.train`` says) and measure its prediction of the whole grid like
    ``probe_loss``.

    Returns:
        ``{"loss": (first, last) step's loss terms, "fit", "zero", "cells"}`` as ``probe_loss``.
    """
    from selfsup_motion_ros.training.trainer import Trainer

    if steps < 1 or not samples:
        raise ValueError(f"probe_network needs steps >= 1 and samples, got steps={steps}, {len(samples)} samples")
    trainer = Trainer(config)
    first = last = None
    for i in range(steps):
        result = trainer.step(samples, prepared=trainer.prepare(samples, rng=np.random.default_rng([7, i])))
        first, last = first or result.losses, result.losses
    plain = dataclasses.replace(config, train=dataclasses.replace(config.train, crop_cells=0, augment=False))
    inputs = sample_batch(samples, plain, horizons_s=trainer.horizons_s, rng=np.random.default_rng(0),
                          device=trainer.device).inputs
    trainer.model.eval()
    with torch.no_grad():
        flow = trainer.model(inputs.points, inputs.frame_index, inputs.batch_size).float()
    out: dict[str, object] = {"loss": (first, last)}
    out.update(_measure(flow, samples, config))
    return out
