"""The ``train:`` config section: optimiser, schedule, batching and checkpointing (defaults: the paper's)."""

from __future__ import annotations

from dataclasses import dataclass

from selfsup_motion_ros.core.checks import require

MODES = ("self_supervised", "supervised", "zero")
PRECISIONS = ("auto", "fp32", "bf16")
LABEL_SOURCES = ("pseudo", "oracle")


@dataclass(frozen=True)
class TrainConfig:
    """Offline and online training.

    Attributes:
        mode: ``self_supervised`` (the paper), ``supervised`` (ground-truth motion, the upper bound) or ``zero``
            (the zero-flow baseline, nothing learned).
        lr: AdamW learning rate (paper 0.008). weight_decay: AdamW weight decay (0.01).
        anchor_decay: fine-tuning only: after each step every weight moves toward the weight it was loaded with
            by ``lr x anchor_decay`` of the distance (decoupled L2-SP: what one scene's windows pull away from the
            starting checkpoint is pulled back; a time constant of ``1 / (lr x anchor_decay)`` steps). 0 = off.
        lr_step_epochs / lr_gamma: multiply the learning rate by ``lr_gamma`` every ``lr_step_epochs`` (20, 0.5).
        epochs: passes over the training windows (paper 100). batch_size: windows per step (paper 64).
        max_grad_norm: clip the gradient norm (0 = off, as the paper).
        explode_factor: a step whose loss is above this factor times the median of the last 50 losses is skipped
            and counted, like a NaN loss (0 = only non-finite losses are skipped).
        checkpoint_every_steps: write a checkpoint every this many steps (and at every epoch end).
        keep_checkpoints: keep the newest this many checkpoints.
        seed: seeds the window order and the model initialisation.
        num_threads: torch intra-op threads of an offline run (``train``, ``results``, ``probe-loss`` set them for
            their process; 0 = torch's default). The trainer node's come from its own ``num_threads`` setting.
        supervised_every_s: spacing of the ground-truth samples taken from bags in supervised mode [s].
        background_weight: supervised mode: weight of background cells (no object's majority) against 1 for object
            cells; MotionNet weighs background 0.005 so the few moving cells are not drowned by the static world.
        moving_weight: supervised mode: extra weight of cells that move more than 0.5 m in 1 s (one cell in a
            hundred moves; without it the loss is nearly all "predict zero"). 1 = no extra weight.
        freeze_norm_stats: keep BatchNorm running statistics as loaded (online fine-tuning: batches of a few windows
            would drag them around and every published prediction with them); the weights still train.
        crop_cells: train on random square crops of this many cells (0 = the whole grid); the network is fully
            convolutional, so it is trained on crops and run on the whole grid. A multiple of 16.
        moving_crop_share: share of crops centred near a point the labels call dynamic (the rest uniform).
        augment: BEV augmentation: random rotations by multiples of 90 deg and mirror images (prepared data sets).
        labels: the masks and pieces of a prepared data set to train on: ``pseudo`` (from camera flow, the
            product) or ``oracle`` (from ground-truth boxes: a ladder row that tells label errors from learning
            problems).
        precision: ``fp32``, ``bf16`` (autocast; refused where the CPU has no native bf16, where it would be
            emulated and slow) or ``auto`` (bf16 where native: AMX-BF16 / AVX512-BF16 CPU flags or a CUDA GPU with
            bf16, else fp32).
        prefetch: prepare the next batch on a thread while the current one trains.
        registration_workers: processes (started fresh, never forked) that register a prepared data set's dynamic
            clusters in a run's first epoch, beside the step that trains (0 = on the prefetch thread, where numpy's
            many small calls and the step contend for one interpreter lock). Later epochs reuse the registrations.
            A script that trains needs ``if __name__ == "__main__":`` around its work, as started processes import
            it again; where the workers fail, the thread registers instead (with a warning).
    """

    mode: str = "self_supervised"
    lr: float = 0.008
    weight_decay: float = 0.01
    anchor_decay: float = 0.0
    lr_step_epochs: int = 20
    lr_gamma: float = 0.5
    epochs: int = 100
    batch_size: int = 64
    max_grad_norm: float = 0.0
    explode_factor: float = 20.0
    checkpoint_every_steps: int = 200
    keep_checkpoints: int = 3
    seed: int = 0
    num_threads: int = 0
    supervised_every_s: float = 0.5
    background_weight: float = 0.005
    freeze_norm_stats: bool = False
    moving_weight: float = 1.0
    crop_cells: int = 0
    moving_crop_share: float = 0.5
    augment: bool = False
    labels: str = "pseudo"
    precision: str = "fp32"
    prefetch: bool = True
    registration_workers: int = 0

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"train.mode must be one of {MODES}, got {self.mode!r}")
        require("train.", "> 0", lr=self.lr, lr_gamma=self.lr_gamma, supervised_every_s=self.supervised_every_s)
        require("train.", ">= 1", lr_step_epochs=self.lr_step_epochs, epochs=self.epochs, batch_size=self.batch_size,
                checkpoint_every_steps=self.checkpoint_every_steps, keep_checkpoints=self.keep_checkpoints)
        require("train.", ">= 0", weight_decay=self.weight_decay, anchor_decay=self.anchor_decay,
                max_grad_norm=self.max_grad_norm,
                explode_factor=self.explode_factor, num_threads=self.num_threads,
                background_weight=self.background_weight, crop_cells=self.crop_cells,
                registration_workers=self.registration_workers)
        require("train.", "> 0", moving_weight=self.moving_weight)
        if self.lr * self.anchor_decay > 1:
            raise ValueError(f"train.lr x train.anchor_decay must be at most 1 (the share of the way back to the "
                             f"starting weights a step takes), got {self.lr} x {self.anchor_decay}")
        if self.crop_cells % 16:
            raise ValueError(f"train.crop_cells must be 0 or a multiple of 16 cells, got {self.crop_cells}")
        if not 0 <= self.moving_crop_share <= 1:
            raise ValueError(f"train.moving_crop_share must be in [0, 1], got {self.moving_crop_share}")
        if self.precision not in PRECISIONS:
            raise ValueError(f"train.precision must be one of {PRECISIONS}, got {self.precision!r}")
        if self.labels not in LABEL_SOURCES:
            raise ValueError(f"train.labels must be one of {LABEL_SOURCES}, got {self.labels!r}")


SYNCHRONOUS_MODES = ("NORMAL", "FULL")


@dataclass(frozen=True)
class ReplayConfig:
    """The ``replay`` config section: where the buffer lives, its bounds, and how the trainer samples it.

    ``max_bytes`` counts window payload bytes [B]; ``half_life_windows`` is the recency half-life measured in windows
    inserted since (a window that many inserts old has half the recency weight of the newest one).

    How much of the old domain online training keeps: ``source_path`` names a replay buffer of windows from the
    domain the starting checkpoint learned on (``selfsup-motion label`` of a training scene writes one), and each
    window of a batch comes from it with probability ``source_fraction`` (uniformly), else from the live buffer.
    """

    path: str = "runs/replay/buffer.sqlite"
    max_windows: int = 5000
    max_bytes: int = 4 * 1024**3
    synchronous: str = "NORMAL"
    recency_fraction: float = 0.5
    half_life_windows: float = 500.0
    source_path: str = ""
    source_fraction: float = 0.0

    def __post_init__(self) -> None:
        check_bounds(self.max_windows, self.max_bytes)
        check_synchronous(self.synchronous)
        check_recency(self.recency_fraction, self.half_life_windows)
        if not 0.0 <= self.source_fraction < 1.0:
            raise ValueError(f"replay.source_fraction must be in [0, 1), got {self.source_fraction}")


@dataclass(frozen=True)
class PromotionConfig:
    """The ``promotion:`` section.

    Attributes:
        enabled: score candidates before serving them (false: every checkpoint the trainer writes is served).
        held_back_every: every this-many-th window of the replay buffer, by insert order, is held back from
            training to score candidates (>= 2; 4 keeps three of every four windows for training).
        held_back_windows: candidates are scored on the newest this many held-back windows (one batch).
        min_held_back: nothing new is served until this many held-back windows exist.
        tolerance: relative margin: a candidate is served when its score <= the serving score x (1 + tolerance).
            The two are scored on the same windows with the same deterministic loss, so 0 means "not worse".
        rollback_after: after this many rejected candidates in a row the learner restarts from the serving
            weights with fresh optimiser moments (0 = never).
        keep_served: served checkpoints kept on disk.
        against_start: a candidate must also score not worse than the starting checkpoint on the same windows.
        old_domain_windows: with ``replay.source_path`` (windows of the rig the starting checkpoint learned on), a
            candidate is also scored on this many of its held-back windows (every ``held_back_every``-th, never
            trained on) and served only when it is not worse there than the starting checkpoint in every term:
            the forgetting check (0, or no source path: unchecked).
        score_terms: the loss terms that judge a candidate, each on its own: it must be not worse in every one
            (e.g. ``[chamfer, static, rigidity]``); empty = the training loss's total. A term the learner may fit
            wrongly (labels it makes itself, like the registration's) is a poor judge.
    """

    enabled: bool = True
    held_back_every: int = 4
    held_back_windows: int = 6
    min_held_back: int = 2
    tolerance: float = 0.0
    rollback_after: int = 3
    keep_served: int = 3
    against_start: bool = True
    old_domain_windows: int = 0
    score_terms: tuple[str, ...] = ()

    @property
    def judged_terms(self) -> tuple[str, ...]:
        """The loss terms a review scores, in order: ``score_terms``, or the total."""
        return self.score_terms or ("total",)

    def __post_init__(self) -> None:
        require("promotion.", ">= 2", held_back_every=self.held_back_every)
        require("promotion.", ">= 1", held_back_windows=self.held_back_windows, min_held_back=self.min_held_back,
                keep_served=self.keep_served)
        require("promotion.", ">= 0", tolerance=self.tolerance, rollback_after=self.rollback_after,
                old_domain_windows=self.old_domain_windows)
        if self.min_held_back > self.held_back_windows:
            raise ValueError(f"promotion.min_held_back ({self.min_held_back}) must not exceed held_back_windows "
                             f"({self.held_back_windows})")


def check_bounds(max_windows: int, max_bytes: int) -> None:
    for name, value in (("max_windows", max_windows), ("max_bytes", max_bytes)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be a positive integer, got {value!r}")


def check_synchronous(synchronous: str) -> None:
    if synchronous not in SYNCHRONOUS_MODES:
        raise ValueError(f"synchronous must be one of {SYNCHRONOUS_MODES}, got {synchronous!r}")


def check_recency(recency_fraction: float, half_life_windows: float | None) -> None:
    if not 0.0 <= recency_fraction <= 1.0:
        raise ValueError(f"recency_fraction must be in [0, 1], got {recency_fraction}")
    if recency_fraction > 0.0 and (half_life_windows is None or not half_life_windows > 0):
        raise ValueError(f"recency_fraction {recency_fraction} > 0 needs half_life_windows > 0, "
                         f"got {half_life_windows}")
