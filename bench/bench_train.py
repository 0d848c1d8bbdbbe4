"""Training throughput (windows per second) of the self-supervised trainer: the original path (labelled windows
on the whole grid in fp32, batches prepared between steps) against the prepared-data-set path (random
crops, BEV augmentation, bf16 autocast where the CPU has native bf16, the next batch prepared on a thread), and
each lever alone, timed round-robin in one run so every path sees the same machine load. Prints the CPU, windows/s
per path and the ratio to the original path; target >= 4x.

The original and the config's paths are also timed on the kernels as they were: the losses' nearest-neighbour
search on scipy's cKDTree (before pykdtree, ``model/neighbours.py``), the pillar max with torch's amax backward and the pillar net's
Linear with torch's (before ``model.pillars.pillar_max`` and ``point_linear``). Ratios are to the original path on today's kernels, the conservative
baseline; the last line also gives the run's ratio to the original path on the kernels as they were.

A prepared-data-set run registers each window's dynamic clusters once, in its first epoch, and reuses them in every
later one (``Trainer``'s registration cache); the original path registers them at every step. So the paths are
timed as in a later epoch (registrations cached), the config's path also as in a first one, and the last line is
the whole run of the config's ``train.epochs``: epochs / (1 / first + (epochs - 1) / later) windows/s.

    python bench/bench_train.py [--data runs/dataset] [--steps 4] [--rounds 2] [--batch 8]

Without --data (or when it has no shards) it makes a data set of two 6 s scenes in a temporary directory first.
"""

from __future__ import annotations

import argparse
import contextlib
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from selfsup_motion_ros.config import load_config
from selfsup_motion_ros.core.cpu import describe_cpu, has_native_bf16
from selfsup_motion_ros.model import neighbours, pillars
from selfsup_motion_ros.training.batches import attach_registration
from selfsup_motion_ros.training.prepare import prepare_dataset
from selfsup_motion_ros.training.samples import SampleDataset
from selfsup_motion_ros.training.trainer import Trainer


def _paths(native_bf16: bool, crop: int) -> dict[str, dict]:
    """Each timed path's ``train`` overrides (``windows``: the original path, fed labelled windows)."""
    precision = "bf16" if native_bf16 else "fp32"
    paths = {"original: full grid, fp32, labelled windows": {"windows": True, "crop_cells": 0, "precision": "fp32",
                                                             "prefetch": False, "augment": False},
             f"crop {crop} cells, fp32": {"crop_cells": crop, "precision": "fp32", "prefetch": False, "augment": False}}
    if native_bf16:  # without it the bf16 row would be the fp32 one again
        paths[f"crop {crop} + bf16"] = {"crop_cells": crop, "precision": "bf16", "prefetch": False, "augment": False}
    paths[f"crop {crop} + {precision} + prefetch thread"] = {"crop_cells": crop, "precision": precision,
                                                             "prefetch": True, "augment": False}
    paths[f"crop {crop} + {precision} + prefetch + augmentation"] = {"crop_cells": crop, "precision": precision,
                                                                     "prefetch": True, "augment": True}
    return paths


def _config_path(paths: dict[str, dict], augment: bool) -> str:
    """The name of the path the config trains on (crops, its precision, prefetch, its augmentation)."""
    return [name for name, spec in paths.items() if spec.get("prefetch") and spec.get("augment") == augment][0]


@contextlib.contextmanager
def _kernels(previous: bool):
    """Today's kernels, or (``previous``) the search on cKDTree for every norm and torch's pillar-max and Linear
    backward."""
    kept = neighbours._search, pillars.pillar_max, pillars.point_linear
    if previous:
        neighbours._search = neighbours._search_ckdtree
        pillars.pillar_max = pillars._scatter_amax  # with torch's backward
        pillars.point_linear = torch.nn.functional.linear
    try:
        yield
    finally:
        neighbours._search, pillars.pillar_max, pillars.point_linear = kept


def _windows_per_second(trainer: Trainer, dataset: SampleDataset, *, windows: bool, steps: int, batch: int,
                        start: int, first_epoch: bool = False) -> float:
    """Time ``steps`` steps through ``Trainer.fit``'s own loop (prefetch included) on a slice of the data set: as in
    a later epoch (the slice's registrations computed before the clock starts) or, ``first_epoch``, a first one."""
    n = steps * batch
    order = (np.arange(n) + start) % len(dataset)
    load = (lambda idx: [s.window for s in dataset.load(order[idx])]) if windows else \
        (lambda idx: dataset.load(order[idx]))
    trainer.registration_cache.clear()
    if not windows and not first_epoch:
        attach_registration(dataset.load(order), trainer.config, cache=trainer.registration_cache)
    trainer.epoch, trainer.batch_in_epoch = 0, 0
    trainer.epoch_batches = lambda num: [np.arange(i, i + batch) for i in range(0, num, batch)]
    began = time.perf_counter()
    trainer.fit(load, n, checkpoint_dir="unused")
    return n / (time.perf_counter() - began)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", default="runs/dataset", help="prepared data set (default runs/dataset)")
    parser.add_argument("--config", default="config/cpu_small.yaml", help="model and loss config")
    parser.add_argument("--steps", type=int, default=4, help="timed steps per path and round")
    parser.add_argument("--rounds", type=int, default=2, help="round-robin rounds")
    parser.add_argument("--batch", type=int, default=8, help="windows per step")
    parser.add_argument("--threads", type=int, default=2, help="torch threads")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    shards = Path(args.data) / "shards"
    tmp = None
    if not shards.is_dir() or not any(shards.glob("*.npz")):
        tmp = tempfile.TemporaryDirectory()
        print(f"no data set at {args.data}: making a two-scene set in {tmp.name}")
        prepare_dataset(tmp.name, seeds=[5, 6], duration_s=6.0, config=load_config("config/dataset.yaml"),
                        progress=False)
        shards = Path(tmp.name) / "shards"
    dataset = SampleDataset([shards])
    native = has_native_bf16()
    print(f"CPU: {describe_cpu()}; native bf16: {native}; {args.threads} threads; batch {args.batch}; "
          f"{len(dataset)} windows; config {args.config}")
    config = load_config(args.config)
    crop = config.train.crop_cells or 128
    paths = _paths(native, crop)
    config_path = _config_path(paths, config.train.augment)
    workers = config.train.registration_workers
    first = f"{config_path}, first epoch ({workers} registration worker{'s' if workers != 1 else ''})"
    original = next(iter(paths))
    previous_kernels = "the kernels as they were (cKDTree search, torch's pillar-max and Linear backward)"
    # name -> (train overrides, first epoch?, the previous kernels?)
    timed = {name: (spec, False, False) for name, spec in paths.items()}
    timed[f"{original}, {previous_kernels}"] = (paths[original], False, True)
    timed[f"{config_path}, {previous_kernels}"] = (paths[config_path], False, True)
    timed[first] = (paths[config_path], True, False)
    if workers:
        timed[f"{config_path}, first epoch (registered on the prefetch thread)"] = (
            {**paths[config_path], "registration_workers": 0}, True, False)
    trainers = {}
    for name, (spec, first_epoch, previous) in timed.items():
        overrides = {"train": {"batch_size": args.batch, "num_threads": args.threads, "epochs": 1,
                               **{k: v for k, v in spec.items() if k != "windows"}}}
        trainers[name] = Trainer(load_config(args.config, overrides=overrides))
        trainers[name].save = lambda directory: None  # time training, not checkpoint writing
        with _kernels(previous):
            _windows_per_second(trainers[name], dataset, windows=spec.get("windows", False), steps=1,
                                batch=args.batch, start=0, first_epoch=first_epoch)  # warm-up (starts any workers)
    rates: dict[str, list[float]] = {name: [] for name in timed}
    for r in range(args.rounds):
        for name, (spec, first_epoch, previous) in timed.items():
            with _kernels(previous):
                rates[name].append(_windows_per_second(trainers[name], dataset, windows=spec.get("windows", False),
                                                       steps=args.steps, batch=args.batch,
                                                       start=(r + 1) * args.steps * args.batch,
                                                       first_epoch=first_epoch))
    median = {name: float(np.median(values)) for name, values in rates.items()}
    base = median[original]
    width = max(len(name) for name in median) + 1
    print(f"\n{'path (a later epoch: registrations cached, unless named)':<{width}} {'windows/s':>10} {'x original':>11}")
    for name, rate in median.items():
        print(f"{name:<{width}} {rate:>10.2f} {rate / base:>10.2f}x")
    epochs = config.train.epochs
    run = epochs / (1.0 / median[first] + (epochs - 1) / median[config_path])
    was = median[f"{original}, {previous_kernels}"]
    print(f"{f'the config, a {epochs}-epoch run':<{width}} {run:>10.2f} {run / base:>10.2f}x "
          f"({run / was:.2f}x the original path on {previous_kernels})")
    for trainer in trainers.values():
        trainer.close()
    dataset.close()
    if tmp is not None:
        tmp.cleanup()


if __name__ == "__main__":
    main()
