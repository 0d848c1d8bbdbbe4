"""``selfsup-motion train``: train MotionNet offline on bags (self-supervised, supervised or zero-flow).

Self-supervised training reads labelled windows: each BAG is labelled first into OUT/windows/<bag>.sqlite (reused
when it is already there), and ``--windows`` adds existing window files. Supervised training reads the bags' ground
truth. Checkpoints go to OUT/checkpoints; a rerun continues from the newest one (after a kill, too).
Under torchrun (``torchrun --nproc_per_node N -m selfsup_motion_ros.cli train ...``) it trains with DDP.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from selfsup_motion_ros.commands.options import add_preset_option


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bags", nargs="*", metavar="BAG", help="training bags")
    parser.add_argument("--config", help="YAML config (default: built-in defaults)")
    parser.add_argument("--out", required=True, help="run directory (checkpoints/, windows/)")
    parser.add_argument("--windows", nargs="+", default=[], metavar="FILE",
                        help="labelled-window files (replay buffers) to train on as well")
    parser.add_argument("--data", nargs="+", default=[], metavar="DIR",
                        help="prepared data sets (selfsup-motion dataset): pseudo labels, oracle labels (train.labels) "
                             "and ground truth (--mode supervised) of every window; replaces BAGs")
    parser.add_argument("--heldout", nargs="+", default=[], metavar="BAG",
                        help="bags with ground truth for the held-out error curve (OUT/curve.jsonl, OUT/curve.png)")
    parser.add_argument("--eval-every", type=int, default=2000, metavar="WINDOWS",
                        help="evaluate on --heldout every this many training windows (default 2000)")
    parser.add_argument("--eval-frames", type=int, default=24, metavar="N",
                        help="held-out sweeps per evaluation (default 24, spread over the --heldout bags)")
    parser.add_argument("--mode", choices=("self_supervised", "supervised", "zero"), help="override train.mode")
    parser.add_argument("--epochs", type=int, help="override train.epochs")
    parser.add_argument("--max-windows", type=int, metavar="N",
                        help="stop once N training windows have been seen (a budget; resumed runs count on)")
    parser.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                        help="override one config value, e.g. --set train.labels=oracle (YAML value; repeatable)")
    parser.add_argument("--init", metavar="CHECKPOINT", help="start from these weights (not their optimiser)")
    parser.add_argument("--fresh", action="store_true", help="ignore checkpoints already in OUT/checkpoints")
    add_preset_option(parser)


def config_overrides(items: list[str], overrides: dict | None = None) -> dict:
    """``--set SECTION.KEY=VALUE`` items (YAML values) merged into ``overrides`` (a new dict when None)."""
    import yaml

    overrides = {} if overrides is None else overrides
    for item in items:
        key, eq, value = item.partition("=")
        path = key.split(".")
        if not eq or len(path) < 2 or not all(path):
            raise ValueError(f"--set takes SECTION.KEY=VALUE (e.g. train.labels=oracle), got {item!r}")
        node = overrides
        for part in path[:-1]:
            node = node.setdefault(part, {})
        node[path[-1]] = yaml.safe_load(value)
    return overrides


def _overrides(args: argparse.Namespace) -> dict:
    train = {k: v for k, v in (("mode", args.mode), ("epochs", args.epochs)) if v is not None}
    return config_overrides(args.set, {"train": train})


def run(args: argparse.Namespace) -> int:
    from selfsup_motion_ros.core.config import load_config
    from selfsup_motion_ros.evaluation import gt_samples
    from selfsup_motion_ros.training.checkpoint import latest_checkpoint, load_checkpoint
    from selfsup_motion_ros.training.curve import TrainingCurve
    from selfsup_motion_ros.training.datasets import WindowDataset
    from selfsup_motion_ros.training.samples import SampleDataset
    from selfsup_motion_ros.training.trainer import Trainer, ranks_agree

    config = load_config(args.config, overrides=_overrides(args), presets=args.preset)
    out = Path(args.out)
    checkpoints = out / "checkpoints"
    if args.data and args.bags:
        raise ValueError("give training BAGs or --data prepared data sets, not both")
    if args.fresh or latest_checkpoint(checkpoints) is None:
        trainer = Trainer(config)
        if args.init:
            trainer.load(load_checkpoint(args.init), weights_only=True)
    else:
        trainer = Trainer.resume_or_new(config, checkpoints)
        if args.epochs is not None:  # a longer budget for a resumed run; the epoch-stepped schedule goes on as it was
            trainer.config = dataclasses.replace(
                trainer.config, train=dataclasses.replace(trainer.config.train, epochs=args.epochs))
        print(f"resuming {latest_checkpoint(checkpoints)} at epoch {trainer.epoch}, step {trainer.stats.steps} "
              f"(of {trainer.config.train.epochs} epochs)")
    mode = trainer.config.train.mode
    if mode == "zero":
        path = trainer.save(checkpoints)
        print(f"zero-flow baseline checkpoint: {path}")
        return 0
    curve = TrainingCurve(out, trainer, heldout=args.heldout, every_windows=args.eval_every,
                          frames=args.eval_frames) if args.heldout and trainer.rank == 0 else None
    fit = {"checkpoint_dir": checkpoints, "on_step": curve.on_step if curve else None,
           "max_windows": args.max_windows}
    if args.data:
        dataset = SampleDataset([Path(d) / "shards" if (Path(d) / "shards").is_dir() else d for d in args.data])
        print(f"training ({mode}, {trainer.config.train.labels} labels) on {len(dataset)} windows of "
              f"{len(dataset.shards)} scenes")
        stats = trainer.fit(dataset.load, len(dataset), **fit)
        dataset.close()
    elif mode == "supervised":
        if not args.bags:
            raise ValueError("supervised training needs bags with ground truth (or --data)")
        samples = [s for bag in args.bags for s in gt_samples(bag, trainer.config)]
        stats = trainer.fit(lambda idx: [samples[i] for i in idx], len(samples), **fit)
    else:
        window_files = [Path(p) for p in args.windows] + [_labelled(bag, trainer.config, out) for bag in args.bags]
        dataset = WindowDataset(window_files)
        print(f"training on {len(dataset)} windows from {len(window_files)} file(s)")
        stats = trainer.fit(dataset.load, len(dataset), **fit)
        dataset.close()
    if curve is not None:
        curve.evaluate()
        print(f"training curve: {curve.plot()}")
    if not ranks_agree(trainer.model):
        raise RuntimeError("DDP ranks ended with different parameters")
    if trainer.world_size > 1:
        print(f"rank {trainer.rank}/{trainer.world_size}: parameters agree across ranks")
    print(f"trained {stats.steps} steps, skipped {stats.skipped or 'none'}; newest checkpoint "
          f"{latest_checkpoint(checkpoints)}")
    return 0


def _labelled(bag: str, config, out: Path) -> Path:
    """OUT/windows/<bag>/windows.sqlite, labelling the bag first with this run's config (saved beside it) when that
    file is not there yet."""
    import yaml

    from selfsup_motion_ros.core.config import to_dict
    from selfsup_motion_ros.training.windows_file import WINDOWS_NAME, label_bag_to_file

    target = out / "windows" / Path(bag).name
    windows = target / WINDOWS_NAME
    if not windows.is_file():
        target.mkdir(parents=True, exist_ok=True)
        (target / "config.yaml").write_text(yaml.safe_dump(to_dict(config), sort_keys=False))
        if label_bag_to_file(bag, config, target).path is None:
            raise ValueError(f"labelling {bag} produced no windows")
    return windows
