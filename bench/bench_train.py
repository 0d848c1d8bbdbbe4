"""Training throughput (windows per second) of the self-supervised trainer: the original path (labelled windows
on the whole 256 x 256 grid in fp32, batches prepared between steps) against the prepared-data-set path (random
crops, BEV augmentation, bf16 autocast where the CPU has native bf16, the next batch prepared on a thread), and
each lever alone, timed round-robin in one run so every path sees the same machine load. Prints the CPU, windows/s
per path and the ratio to the original path; target >= 4x.

    python bench/bench_train.py [--data runs/dataset] [--steps 4] [--rounds 2] [--batch 8]

Without --data (or when it has no shards) it makes a one-scene data set in a temporary directory first.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from selfsup_motion_ros.config import load_config
from selfsup_motion_ros.core.cpu import describe_cpu, has_native_bf16
from selfsup_motion_ros.training.prepare import prepare_dataset
from selfsup_motion_ros.training.samples import SampleDataset
from selfsup_motion_ros.training.trainer import Trainer


def _paths(native_bf16: bool, crop: int) -> dict[str, dict]:
    bf16 = "bf16" if native_bf16 else "fp32"
    return {
        "original: full grid, fp32, labelled windows": {"windows": True},
        f"crop {crop} cells, fp32": {"crop_cells": crop, "precision": "fp32", "prefetch": False, "augment": False},
        f"crop {crop} + {bf16}": {"crop_cells": crop, "precision": bf16, "prefetch": False, "augment": False},
        f"crop {crop} + {bf16} + prefetch thread": {"crop_cells": crop, "precision": bf16, "prefetch": True,
                                                    "augment": False},
        f"crop {crop} + {bf16} + prefetch + augmentation (the config)": {"crop_cells": crop, "precision": bf16,
                                                                         "prefetch": True, "augment": True},
    }


def _windows_per_second(trainer: Trainer, dataset: SampleDataset, *, windows: bool, steps: int, batch: int,
                        start: int) -> float:
    """Time ``steps`` steps through ``Trainer.fit``'s own loop (prefetch included) on a slice of the data set."""
    n = steps * batch
    order = (np.arange(n) + start) % len(dataset)
    load = (lambda idx: [s.window for s in dataset.load(order[idx])]) if windows else \
        (lambda idx: dataset.load(order[idx]))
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
        print(f"no data set at {args.data}: making a one-scene set in {tmp.name}")
        prepare_dataset(tmp.name, seeds=[5], duration_s=4.0, config=load_config("config/dataset.yaml"),
                        progress=False)
        shards = Path(tmp.name) / "shards"
    dataset = SampleDataset([shards])
    native = has_native_bf16()
    print(f"CPU: {describe_cpu()}; native bf16: {native}; {args.threads} threads; batch {args.batch}; "
          f"{len(dataset)} windows; config {args.config}")
    crop = load_config(args.config).train.crop_cells or 128
    paths = _paths(native, crop)
    trainers = {}
    for name, spec in paths.items():
        overrides = {"train": {"batch_size": args.batch, "num_threads": args.threads, "epochs": 1,
                               **{k: v for k, v in spec.items() if k != "windows"}}}
        trainers[name] = Trainer(load_config(args.config, overrides=overrides))
        trainers[name].save = lambda directory: None  # time training, not checkpoint writing
        _windows_per_second(trainers[name], dataset, windows=spec.get("windows", False), steps=1,
                            batch=args.batch, start=0)  # warm-up
    rates: dict[str, list[float]] = {name: [] for name in paths}
    for r in range(args.rounds):
        for name, spec in paths.items():
            rates[name].append(_windows_per_second(trainers[name], dataset, windows=spec.get("windows", False),
                                                   steps=args.steps, batch=args.batch,
                                                   start=(r + 1) * args.steps * args.batch))
    base = float(np.median(rates[next(iter(paths))]))
    print(f"\n{'path':<62} {'windows/s':>10} {'x original':>11}")
    for name, values in rates.items():
        rate = float(np.median(values))
        print(f"{name:<62} {rate:>10.2f} {rate / base:>10.2f}x")
    dataset.close()
    if tmp is not None:
        tmp.cleanup()


if __name__ == "__main__":
    main()
