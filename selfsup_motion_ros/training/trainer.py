"""The trainer: one optimisation step at a time (online fine-tuning) or epochs over a dataset (offline), for the
self-supervised losses, the supervised baseline or the zero-flow baseline; checkpoints that resume after a kill;
torch.distributed DDP when started by torchrun.

Non-finite or exploding losses skip the step on every rank together (the decision is all-reduced before backward,
so DDP never waits on a rank that skipped) and are counted; a checkpoint never holds a NaN.
"""

from __future__ import annotations

import copy
import math
import multiprocessing
import os
import statistics
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from torch import nn
from tqdm import tqdm

from selfsup_motion_ros.config import Config, load_config
from selfsup_motion_ros.core.config import to_dict
from selfsup_motion_ros.core.cpu import has_native_bf16
from selfsup_motion_ros.core.thread_pools import limit_blas_threads
from selfsup_motion_ros.labels.window import LabelledWindow
from selfsup_motion_ros.model.builder import model_for
from selfsup_motion_ros.model.inputs import Crop
from selfsup_motion_ros.model.losses import (SelfSupervisedLoss, SupervisedMotionLoss, ground_truth_cell_states,
                                             state_loss)
from selfsup_motion_ros.training.batches import (ModelInput, SampleBatch, sample_batch, self_supervised_batch,
                                                 supervised_batch, uses_registration)
from selfsup_motion_ros.training.checkpoint import Checkpoint, latest_checkpoint, load_checkpoint, save_checkpoint
from selfsup_motion_ros.training.samples import TrainingSample


@dataclass
class StepResult:
    """What one step did: the loss terms (floats), or why it was skipped."""

    losses: dict[str, float]
    skipped: str | None = None


@dataclass
class TrainerStats:
    steps: int = 0
    windows_seen: int = 0
    skipped: dict[str, int] = field(default_factory=dict)
    last_losses: dict[str, float] = field(default_factory=dict)


def autocast_dtype(precision: str, device: str) -> torch.dtype | None:
    """The autocast dtype of a ``train.precision`` on ``device``: None (fp32) or torch.bfloat16.

    ``auto`` picks bf16 only where it is native (CPU flags AMX-BF16 / AVX512-BF16, or a CUDA GPU with bf16); an
    explicit ``bf16`` where it would be emulated is refused, since emulated bf16 convs are slower by orders of
    magnitude than fp32.
    """
    if precision == "fp32":
        return None
    if device.startswith("cuda"):
        native = torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    else:
        native = has_native_bf16()
    if precision == "bf16" and not native:
        raise ValueError(f"train.precision bf16: {device} has no native bf16 (CPU flags amx_bf16 / avx512_bf16); "
                         f"use fp32 or auto")
    return torch.bfloat16 if native else None


def distributed_context() -> tuple[int, int]:
    """(rank, world size): from torchrun's environment (initialising the gloo / nccl group once), else (0, 1)."""
    if "WORLD_SIZE" not in os.environ or int(os.environ["WORLD_SIZE"]) <= 1:
        return 0, 1
    if not dist.is_initialized():
        dist.init_process_group(backend="nccl" if torch.cuda.is_available() else "gloo")
    return dist.get_rank(), dist.get_world_size()


class Trainer:
    """Model + loss + AdamW + step schedule of one ``Config``."""

    def __init__(self, config: Config, *, model: nn.Module | None = None, state_head_trained: bool = False) -> None:
        """``state_head_trained``: the weights to be loaded hold a trained motion-state head (a fine-tune or a
        resumed run), which ``loss.state_weight`` 0 keeps as it is; a new head needs ``state_weight`` > 0."""
        self.config = config
        tc = config.train
        self.rank, self.world_size = distributed_context()
        torch.manual_seed(tc.seed)
        self.device = config.model.device
        self.model = (model or model_for(config.model, config.grid, zero_flow=tc.mode == "zero")).to(self.device)
        self._module: nn.Module = self.model
        if self.world_size > 1:
            self._module = nn.parallel.DistributedDataParallel(self.model)
        self.horizons_s = tuple(self.model.horizons_s)
        self._with_state = bool(getattr(self.model, "has_state_head", False))
        trains_state = config.loss.state_weight > 0
        untrained_head = self._with_state and not trains_state and not state_head_trained
        if tc.mode != "zero" and (untrained_head or (trains_state and not self._with_state)):
            raise ValueError(f"a motion-state head (model.motion_state: {self._with_state}) is trained by, and only "
                             f"by, loss.state_weight > 0; got state_weight {config.loss.state_weight}")
        self.optimizer = torch.optim.AdamW(self.model.parameters(), lr=tc.lr, weight_decay=tc.weight_decay)
        self.scheduler = torch.optim.lr_scheduler.StepLR(self.optimizer, step_size=tc.lr_step_epochs,
                                                         gamma=tc.lr_gamma)
        if tc.mode == "supervised":
            self._supervised = SupervisedMotionLoss()
        else:
            self._self_supervised = SelfSupervisedLoss(config.loss, horizons_s=self.horizons_s)
        self.autocast = autocast_dtype(tc.precision, self.device)
        self._recent = deque(maxlen=50)
        # Prepared-data-set samples' cluster registrations (key, labels) -> (N, 2): computed in the first epoch only.
        self.registration_cache: dict[tuple[str, str], np.ndarray] = {}
        self._registration_pool: ProcessPoolExecutor | None = None  # train.registration_workers, once needed
        self._scorer: nn.Module | None = None  # a copy of the model that scores other weights (``score``)
        self._anchor: list[torch.Tensor] | None = None  # the weights fine-tuning started from (``set_anchor``)
        self.stats = TrainerStats()
        self.epoch = 0
        self.batch_in_epoch = 0

    # -- one step ----------------------------------------------------------------------------------------------
    def prepare(self, samples: Sequence[Any], *, rng: np.random.Generator | None = None) -> Any:
        """A step's input from its samples: a ``SampleBatch`` for prepared-data-set samples (augmented, cropped;
        may run on a prefetch thread) and, when the config crops or augments, for labelled windows too (online
        fine-tuning then sees the batches the offline training saw); else the samples as they are (labelled
        windows on the whole grid, ``GtSample``s)."""
        tc = self.config.train
        if samples and isinstance(samples[0], LabelledWindow) and tc.mode == "self_supervised" and \
                tc.labels == "pseudo" and (tc.crop_cells or tc.augment):
            samples = [TrainingSample.from_window(w) for w in samples]
        if samples and isinstance(samples[0], TrainingSample):
            rng = rng if rng is not None else np.random.default_rng([self.config.train.seed, self.stats.steps])
            return sample_batch(samples, self.config, horizons_s=self.horizons_s, rng=rng, device=self.device,
                                registration_cache=self.registration_cache,
                                registration_pool=self._registration_workers(samples))
        return samples

    def _registration_workers(self, samples: Sequence[TrainingSample]) -> ProcessPoolExecutor | None:
        """The ``train.registration_workers`` processes, started when a batch of a prepared data set first needs a
        registration that the cache lacks, and kept until ``close``; None when the config has none or nothing needs
        registering (windows without a key, online, are registered on the calling thread)."""
        workers = self.config.train.registration_workers
        if self._registration_pool is None and workers > 0 and uses_registration(self.config) and \
                any(s.key is not None and (s.key, self.config.train.labels) not in self.registration_cache
                    for s in samples):
            # Spawned, not forked: this process runs torch's threads. One BLAS thread each: the cores are the step's.
            self._registration_pool = ProcessPoolExecutor(
                max_workers=workers, initializer=limit_blas_threads, initargs=(1,),
                mp_context=multiprocessing.get_context("spawn"))
        return self._registration_pool

    def close(self) -> None:
        """Stop the registration worker processes (if any started); the trainer stays usable."""
        if self._registration_pool is not None:
            self._registration_pool.shutdown(wait=True, cancel_futures=True)
            self._registration_pool = None

    def _forward(self, inputs: ModelInput, crop: Crop | None = None, *, module: nn.Module | None = None,
                 autocast: bool = True) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Float32 (B, K, 2, H, W) ungated displacement and the (B, H, W) moving logit (None without a state head),
        of the trained model or of ``module``."""
        with torch.autocast(device_type=self.device.split(":")[0], dtype=self.autocast or torch.float32,
                            enabled=autocast and self.autocast is not None):
            state = {"with_state": True} if self._with_state else {}
            out = (module or self._module)(inputs.points, inputs.frame_index, inputs.batch_size, crop=crop, **state)
        pred, logit = out if self._with_state else (out, None)
        return pred.float(), None if logit is None else logit.float()

    def _supervised_terms(self, pred: torch.Tensor, logit: torch.Tensor | None, target: torch.Tensor,
                          valid: torch.Tensor, weight: torch.Tensor) -> dict[str, torch.Tensor]:
        motion = self._supervised(pred, target, valid=valid, weight=weight)
        if logit is None:
            return {"total": motion}
        state = state_loss(logit, ground_truth_cell_states(target, valid))
        return {"motion": motion, "state": state, "total": motion + self.config.loss.state_weight * state}

    def _losses(self, prepared: Any) -> dict[str, torch.Tensor]:
        supervised = self.config.train.mode == "supervised"
        if isinstance(prepared, SampleBatch):
            pred, logit = self._forward(prepared.inputs, prepared.crop)
            if supervised:
                return self._supervised_terms(pred, logit, prepared.target, prepared.valid, prepared.weight)
            return self._self_supervised(pred, prepared.loss, state_logit=logit)
        if supervised:
            inputs, target, valid, weight = supervised_batch(
                prepared, self.horizons_s, device=self.device, background_weight=self.config.train.background_weight)
            pred, logit = self._forward(inputs)
            return self._supervised_terms(pred, logit, target, valid, weight)
        inputs, loss_batch = self_supervised_batch(prepared, self.config, device=self.device)
        pred, logit = self._forward(inputs)
        return self._self_supervised(pred, loss_batch, state_logit=logit)

    def _skip_reason(self, total: float) -> str | None:
        if not math.isfinite(total):
            return "non_finite_loss"
        factor = self.config.train.explode_factor
        if factor > 0 and len(self._recent) >= 10 and total > factor * statistics.median(self._recent):
            return "exploding_loss"
        return None

    def step(self, samples: Sequence[Any], *, prepared: Any = None) -> StepResult:
        """One optimisation step on a batch of labelled windows, ``GtSample``s (supervised) or prepared-data-set
        samples; ``prepared`` is ``prepare(samples)`` when a prefetch thread made it already."""
        prepared = self.prepare(samples) if prepared is None else prepared
        self.model.train()
        if self.config.train.freeze_norm_stats:
            for module in self.model.modules():
                if isinstance(module, nn.modules.batchnorm._BatchNorm):
                    module.eval()  # normalise with the running statistics and leave them as they are
        self.optimizer.zero_grad(set_to_none=True)
        terms = self._losses(prepared)
        total = terms["total"]
        reason = self._skip_reason(float(total.detach()))
        if self.world_size > 1:  # every rank must take the same decision before DDP's backward
            flag = torch.tensor([0.0 if reason else 1.0], device=self.device)
            dist.all_reduce(flag, op=dist.ReduceOp.MIN)
            reason = reason or ("skipped_on_another_rank" if flag.item() == 0.0 else None)
        losses = {k: float(v.detach()) for k, v in terms.items()}
        if reason is not None:
            self.stats.skipped[reason] = self.stats.skipped.get(reason, 0) + 1
            self.optimizer.zero_grad(set_to_none=True)
            return StepResult(losses, skipped=reason)
        total.backward()
        # One fused norm over all gradients: NaN or inf anywhere makes it non-finite.
        if self.config.train.max_grad_norm > 0:
            norm = nn.utils.clip_grad_norm_(self.model.parameters(), self.config.train.max_grad_norm)
        else:
            grads = [p.grad for p in self.model.parameters() if p.grad is not None]
            norm = nn.utils.get_total_norm(grads) if grads else torch.zeros(())
        if not bool(torch.isfinite(norm)):
            self.stats.skipped["non_finite_gradient"] = self.stats.skipped.get("non_finite_gradient", 0) + 1
            self.optimizer.zero_grad(set_to_none=True)
            return StepResult(losses, skipped="non_finite_gradient")
        self.optimizer.step()
        self._pull_to_anchor()
        self._recent.append(losses["total"])
        self.stats.steps += 1
        self.stats.last_losses = losses
        return StepResult(losses)

    @property
    def loss_terms(self) -> tuple[str, ...]:
        """The self-supervised loss's terms under this config (``score`` can name these), () in other modes."""
        return tuple(self._self_supervised.term_weights) if self.config.train.mode == "self_supervised" else ()

    def check_terms(self, terms: Sequence[str], *, what: str = "score terms") -> None:
        """ValueError naming those of ``terms`` that are neither a term this config's loss computes nor the total."""
        unknown = sorted(set(terms) - {*self.loss_terms, "total"})
        if unknown:
            raise ValueError(f"{what} {unknown} are not terms of this loss (a term of weight 0 is not computed); it "
                             f"has {list(self.loss_terms)}")

    def set_anchor(self, state: Mapping[str, torch.Tensor]) -> None:
        """The weights that ``train.anchor_decay`` pulls the trained ones back to (a state dict of this model; a
        parameter it lacks, a fresh motion-state head's, is anchored where it is now)."""
        if self.config.train.anchor_decay > 0:
            self._anchor = [state.get(name, value).detach().clone().to(self.device)
                            for name, value in self.model.named_parameters()]

    def _pull_to_anchor(self) -> None:
        if self._anchor is None:
            return
        # The scheduled rate: the pull weakens with the schedule, and never goes past the anchor.
        share = min(1.0, self.optimizer.param_groups[0]["lr"] * self.config.train.anchor_decay)
        with torch.no_grad():
            torch._foreach_lerp_(list(self.model.parameters()), self._anchor, share)

    def score(self, windows: Sequence[Any], states: Sequence[Mapping[str, torch.Tensor]], *,
              terms: Sequence[str] = ()) -> list[tuple[float, ...]]:
        """The self-supervised loss of ``windows`` (labelled windows, one batch, whole grid) under each model state
        of ``states`` (state dicts of this model): per state the named ``terms`` in that order, or ``(total,)``;
        no gradient, BatchNorm on its running statistics, fp32 (so two states compare on the loss, not on bf16
        rounding); ``inf`` for every term of weights whose prediction is not finite. Used to decide which
        checkpoint may be served."""
        if self.config.train.mode != "self_supervised":
            raise ValueError(f"scoring needs the self-supervised loss, train.mode is {self.config.train.mode!r}")
        names = tuple(terms) or ("total",)
        self.check_terms(names)
        if self._scorer is None:
            self._scorer = copy.deepcopy(self.model)
        inputs, loss_batch = self_supervised_batch(windows, self.config, device=self.device)
        scores = []
        with torch.no_grad():
            for state in states:
                self._scorer.load_state_dict(state)
                self._scorer.eval()
                pred, logit = self._forward(inputs, module=self._scorer, autocast=False)
                if not bool(torch.isfinite(pred).all()):  # weights gone bad: worse than anything finite
                    scores.append((math.inf,) * len(names))
                    continue
                values = self._self_supervised(pred, loss_batch, state_logit=logit)
                scores.append(tuple(float(values[t]) for t in names))
        return scores

    # -- checkpoints -------------------------------------------------------------------------------------------
    def save(self, directory: str | Path) -> Path | None:
        """Write a checkpoint (rank 0 only; others return None)."""
        if self.rank != 0:
            return None
        return save_checkpoint(
            directory, model_state=self.model.state_dict(), optimizer_state=self.optimizer.state_dict(),
            scheduler_state=self.scheduler.state_dict(), config=to_dict(self.config), step=self.stats.steps,
            epoch=self.epoch, extra={"batch_in_epoch": self.batch_in_epoch, "skipped": dict(self.stats.skipped),
                                     "windows_seen": self.stats.windows_seen},
            keep_last=self.config.train.keep_checkpoints)

    def load(self, checkpoint: Checkpoint, *, weights_only: bool = False) -> None:
        """Restore the model (and, unless ``weights_only``, the optimiser, schedule and progress).

        With ``weights_only`` the checkpoint may lack the motion-state head: a trained motion model gains a fresh
        one (``--init`` of a model trained before it had one), which ``loss.state_weight`` 0 would leave
        untrained (raises); any other mismatch raises."""
        if weights_only:
            missing, unexpected = self.model.load_state_dict(checkpoint.model_state, strict=False)
            fresh_head = any(k.startswith("net.state_head.") for k in missing)
            missing = [k for k in missing if not k.startswith("net.state_head.")]
            if missing or unexpected:
                raise ValueError(f"checkpoint {checkpoint.checkpoint_id} does not fit this model: missing {missing}, "
                                 f"unexpected {unexpected}")
            if fresh_head and self.config.loss.state_weight == 0:
                raise ValueError(f"checkpoint {checkpoint.checkpoint_id} has no motion-state head, and "
                                 f"loss.state_weight 0 would leave the fresh one untrained")
            self.set_anchor(checkpoint.model_state)
            return
        self.model.load_state_dict(checkpoint.model_state)
        if checkpoint.optimizer_state:
            self.optimizer.load_state_dict(checkpoint.optimizer_state)
        if checkpoint.scheduler_state:
            self.scheduler.load_state_dict(checkpoint.scheduler_state)
        self.stats.steps = checkpoint.step
        self.epoch = checkpoint.epoch
        self.batch_in_epoch = int(checkpoint.extra.get("batch_in_epoch", 0))
        self.stats.skipped = dict(checkpoint.extra.get("skipped", {}))
        self.stats.windows_seen = int(checkpoint.extra.get("windows_seen", 0))

    @classmethod
    def resume_or_new(cls, config: Config, directory: str | Path) -> Trainer:
        """A trainer continuing the newest checkpoint in ``directory`` (with that checkpoint's config), or new."""
        path = latest_checkpoint(directory)
        if path is None:
            return cls(config)
        checkpoint = load_checkpoint(path)
        trainer = cls(load_config(overrides=checkpoint.config), state_head_trained=True)
        trainer.load(checkpoint)
        return trainer

    # -- epochs ------------------------------------------------------------------------------------------------
    def epoch_batches(self, num_samples: int) -> list[np.ndarray]:
        """This rank's batches of sample indices for the current epoch: a seeded shuffle, sharded over ranks;
        every rank gets the same number of batches."""
        order = np.random.default_rng(self.config.train.seed + self.epoch).permutation(num_samples)
        per_rank = num_samples // self.world_size
        mine = order[self.rank * per_rank:(self.rank + 1) * per_rank]
        size = self.config.train.batch_size
        return [mine[i:i + size] for i in range(0, len(mine) - size + 1, size)] or ([mine] if len(mine) else [])

    def fit(self, load_samples: Callable[[np.ndarray], list], num_samples: int, *, checkpoint_dir: str | Path,
            on_step: Callable[[StepResult], None] | None = None, max_windows: int | None = None) -> TrainerStats:
        """Train for the configured epochs (continuing a resumed epoch where it stopped), or until ``max_windows``
        training windows have been seen in all (a budget that a resumed run counts on from its checkpoint)."""
        if num_samples < self.world_size:
            raise ValueError(f"{num_samples} training samples cannot feed {self.world_size} ranks")
        tc = self.config.train
        while self.epoch < tc.epochs:
            batches = self.epoch_batches(num_samples)
            bar = tqdm(total=len(batches), initial=self.batch_in_epoch, desc=f"epoch {self.epoch + 1}/{tc.epochs}",
                       disable=self.rank != 0, unit="step", dynamic_ncols=True)
            ahead = _Prefetcher(self, load_samples, batches, start=self.batch_in_epoch, epoch=self.epoch,
                                threaded=tc.prefetch)
            for i in range(self.batch_in_epoch, len(batches)):
                if max_windows is not None and self.stats.windows_seen >= max_windows:
                    break
                samples, prepared = ahead.get(i)
                result = self.step(samples, prepared=prepared)
                self.batch_in_epoch = i + 1
                self.stats.windows_seen += len(samples)
                bar.update(1)
                bar.set_postfix({k: f"{v:.4f}" for k, v in result.losses.items() if k == "total"}
                                | ({"skipped": result.skipped} if result.skipped else {}))
                if on_step is not None:
                    on_step(result)
                if self.stats.steps and self.stats.steps % tc.checkpoint_every_steps == 0 and not result.skipped:
                    self.save(checkpoint_dir)
            ahead.close()
            bar.close()
            if max_windows is not None and self.stats.windows_seen >= max_windows:
                self.save(checkpoint_dir)
                break
            self.epoch += 1
            self.batch_in_epoch = 0
            self.scheduler.step()
            self.save(checkpoint_dir)
        return self.stats


class _Prefetcher:
    """Loads and prepares batch i + 1 on one thread while batch i trains (threads, not processes: nothing forks a
    process that runs torch). Batch i's augmentation draws from a generator seeded by (seed, epoch, i), so a resumed
    epoch sees the same batches."""

    def __init__(self, trainer: Trainer, load_samples: Callable[[np.ndarray], list], batches: list[np.ndarray], *,
                 start: int, epoch: int, threaded: bool) -> None:
        self._trainer, self._load, self._batches, self._epoch = trainer, load_samples, batches, epoch
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="prefetch") if threaded else None
        self._pending: dict[int, Future] = {}
        self._submit(start)

    def _make(self, i: int) -> tuple[list, Any]:
        samples = self._load(self._batches[i])
        rng = np.random.default_rng([self._trainer.config.train.seed, self._epoch, i])
        return samples, self._trainer.prepare(samples, rng=rng)

    def _submit(self, i: int) -> None:
        if self._pool is not None and i < len(self._batches):
            self._pending[i] = self._pool.submit(self._make, i)

    def get(self, i: int) -> tuple[list, Any]:
        future = self._pending.pop(i, None)
        self._submit(i + 1)
        return future.result() if future is not None else self._make(i)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)


def parameter_digest(model: nn.Module) -> torch.Tensor:
    """(P,) float64 per-parameter sums and squared sums: equal on every rank iff DDP kept the replicas in step."""
    return torch.stack([v for p in model.parameters() for v in (p.detach().double().sum(),
                                                                 p.detach().double().square().sum())])


def ranks_agree(model: nn.Module, *, atol: float = 1e-9) -> bool:
    """True when every rank's parameters match rank 0's (trivially True without torch.distributed)."""
    if not (dist.is_available() and dist.is_initialized()) or dist.get_world_size() == 1:
        return True
    mine = parameter_digest(model)
    gathered = [torch.zeros_like(mine) for _ in range(dist.get_world_size())]
    dist.all_gather(gathered, mine)
    return all(torch.allclose(g, gathered[0], atol=atol, rtol=0) for g in gathered)


def end_distributed(*, wait: bool) -> None:
    """Tear the process group down (no-op without one), after every rank got here when ``wait``.

    Left to interpreter exit, gloo's threads are destroyed while still joinable and the rank aborts
    ("terminate called without an active exception"), failing a run that trained correctly. A rank that failed
    does not wait: its peers may never reach the barrier.
    """
    if dist.is_available() and dist.is_initialized():
        try:
            if wait:
                dist.barrier()
        finally:
            dist.destroy_process_group()
