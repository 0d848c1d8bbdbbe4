"""An offline training run in a run directory: the trainer to start or resume, and its data (window files, prepared
data sets or bags with ground truth) trained on until its epochs or its window budget are spent.

Layout of a run directory OUT: OUT/checkpoints (versioned; a rerun continues from the newest, after a kill too) and
OUT/windows/<bag>/windows.sqlite (a training bag's labelled windows, made once with the run's config and reused).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from pathlib import Path

import yaml

from selfsup_motion_ros.config import Config, load_config
from selfsup_motion_ros.core.config import to_dict
from selfsup_motion_ros.data.gt_samples import gt_samples
from selfsup_motion_ros.training.checkpoint import latest_checkpoint, load_checkpoint
from selfsup_motion_ros.training.batches import uses_registration
from selfsup_motion_ros.training.datasets import WindowDataset
from selfsup_motion_ros.training.registration_store import STORE_DIR, RegistrationStore
from selfsup_motion_ros.training.samples import SampleDataset
from selfsup_motion_ros.training.trainer import StepResult, Trainer, TrainerStats
from selfsup_motion_ros.training.windows_file import WINDOWS_NAME, label_bag_to_file

CHECKPOINTS = "checkpoints"


def fine_tuning_config(config: Config, *, start_config: dict | None, registration_scale: float = 1.0,
                       state_scale: float = 1.0) -> Config:
    """The config an online fine-tune trains and scores with: the network is the starting checkpoint's (its
    ``model`` and ``grid`` sections, from ``start_config``, win over ``config``'s; None: a new network of
    ``config``'s), and the registration and motion-state terms are scaled (the trainer node's
    ``registration_scale`` and ``state_scale``)."""
    if start_config is not None:
        own = load_config(overrides=start_config)
        config = dataclasses.replace(config, model=own.model, grid=own.grid)
    loss = config.loss
    return dataclasses.replace(config, loss=dataclasses.replace(
        loss, registration_weight=loss.registration_weight * registration_scale,
        state_weight=loss.state_weight * state_scale))


def open_trainer(config: Config, out: str | Path, *, init: str | Path | None = None, fresh: bool = False,
                 epochs: int | None = None) -> Trainer:
    """The trainer of run directory ``out``: resuming its newest checkpoint (with that checkpoint's config; a given
    ``epochs`` extends its budget, the epoch-stepped schedule going on as it was), else new with ``config``, starting
    from the weights of ``init`` (not its optimiser) when given. ``fresh`` ignores the run's checkpoints."""
    checkpoints = Path(out) / CHECKPOINTS
    if fresh or latest_checkpoint(checkpoints) is None:
        trainer = Trainer(config, state_head_trained=init is not None)
        if init is not None:
            trainer.load(load_checkpoint(init), weights_only=True)
        return trainer
    trainer = Trainer.resume_or_new(config, checkpoints)
    if init is not None and trainer.config.train.anchor_decay > 0:  # where the fine-tune began, not where it stopped
        trainer.set_anchor(load_checkpoint(init).model_state)
    if epochs is not None:
        trainer.config = dataclasses.replace(trainer.config,
                                             train=dataclasses.replace(trainer.config.train, epochs=epochs))
    return trainer


def train_run(trainer: Trainer, out: str | Path, *, bags: Sequence[str | Path] = (),
              windows: Sequence[str | Path] = (), data: Sequence[str | Path] = (), max_windows: int | None = None,
              on_step: Callable[[StepResult], None] | None = None) -> TrainerStats:
    """Train ``trainer`` (see ``open_trainer``) in run directory ``out`` on its mode's data, and return its stats.

    Args:
        bags: self-supervised: bags labelled into OUT/windows first (reused when there); supervised: bags with
            ground truth, whose samples are the training data.
        windows: window files (replay buffers) to train on as well (self-supervised).
        data: prepared data sets (``selfsup-motion dataset``), instead of bags and window files.
        max_windows: stop once this many training windows have been seen in all (resumed runs count on).
        on_step: called after every step (the held-out curve, ``evaluation.curve``).

    Raises:
        ValueError: no data for the mode, bags and data sets both given, or a bag that labels into no window.
    """
    out = Path(out)
    checkpoints = out / CHECKPOINTS
    mode = trainer.config.train.mode
    if data and (bags or windows):
        raise ValueError("give training bags / window files or prepared data sets, not both")
    if mode == "zero":
        trainer.save(checkpoints)
        return trainer.stats
    fit = {"checkpoint_dir": checkpoints, "on_step": on_step, "max_windows": max_windows}
    store = None
    if data:
        dataset = SampleDataset([Path(d) / "shards" if (Path(d) / "shards").is_dir() else Path(d) for d in data])
        print(f"training ({mode}, {trainer.config.train.labels} labels) on {len(dataset)} windows of "
              f"{len(dataset.shards)} scenes")
        if uses_registration(trainer.config):
            store = RegistrationStore(dataset.shards, trainer.config)
            found = store.load_into(trainer.registration_cache)
            print(f"cluster registrations of {found} windows read from the data set's {STORE_DIR}/{store.digest}")
    elif mode == "supervised":
        if not bags:
            raise ValueError("supervised training needs bags with ground truth (or prepared data sets)")
        samples = [s for bag in bags for s in gt_samples(bag, trainer.config)]
        return trainer.fit(lambda idx: [samples[i] for i in idx], len(samples), **fit)
    else:
        files = [Path(p) for p in windows] + [labelled_windows(bag, trainer.config, out) for bag in bags]
        if not files:
            raise ValueError("self-supervised training needs bags or window files (or prepared data sets)")
        dataset = WindowDataset(files)
        print(f"training on {len(dataset)} windows from {len(files)} file(s)")
    try:
        return trainer.fit(dataset.load, len(dataset), **fit)
    finally:
        trainer.close()
        if store is not None:
            store.save(trainer.registration_cache)
        dataset.close()


def labelled_windows(bag: str | Path, config: Config, out: str | Path) -> Path:
    """OUT/windows/<bag>/windows.sqlite, labelling the bag first with ``config`` (saved beside it) when that file is
    not there yet.

    Raises:
        ValueError: the bag labels into no window.
    """
    target = Path(out) / "windows" / Path(bag).name
    path = target / WINDOWS_NAME
    if not path.is_file():
        target.mkdir(parents=True, exist_ok=True)
        (target / "config.yaml").write_text(yaml.safe_dump(to_dict(config), sort_keys=False))
        if label_bag_to_file(bag, config, target).path is None:
            raise ValueError(f"labelling {bag} produced no windows")
    return path
