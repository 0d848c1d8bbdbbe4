"""``selfsup-motion train``: train MotionNet offline on bags (self-supervised, supervised or zero-flow).

Self-supervised training reads labelled windows: each BAG is labelled first into OUT/windows/<bag>.sqlite (reused
when it is already there), and ``--windows`` adds existing window files. Supervised training reads the bags' ground
truth. Checkpoints go to OUT/checkpoints; a rerun continues from the newest one (after a kill, too).
Under torchrun (``torchrun --nproc_per_node N -m selfsup_motion_ros.cli train ...``) it trains with DDP.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from selfsup_motion_ros.commands.options import add_preset_option, set_overrides, use_train_threads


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


def _overrides(args: argparse.Namespace) -> dict:
    train = {k: v for k, v in (("mode", args.mode), ("epochs", args.epochs)) if v is not None}
    return set_overrides(args.set, {"train": train})


def run(args: argparse.Namespace) -> int:
    from selfsup_motion_ros.training.trainer import end_distributed

    try:
        code = _train(args)
    except BaseException:
        end_distributed(wait=False)
        raise
    end_distributed(wait=True)
    return code


def _train(args: argparse.Namespace) -> int:
    from selfsup_motion_ros.config import load_config
    from selfsup_motion_ros.evaluation.curve import TrainingCurve
    from selfsup_motion_ros.training.checkpoint import latest_checkpoint
    from selfsup_motion_ros.training.run import CHECKPOINTS, open_trainer, train_run
    from selfsup_motion_ros.training.trainer import ranks_agree

    config = load_config(args.config, overrides=_overrides(args), presets=args.preset)
    use_train_threads(config)
    out = Path(args.out)
    checkpoints = out / CHECKPOINTS
    if args.data and args.bags:
        raise ValueError("give training BAGs or --data prepared data sets, not both")
    resumed = not args.fresh and latest_checkpoint(checkpoints) is not None
    trainer = open_trainer(config, out, init=None if resumed else args.init, fresh=args.fresh, epochs=args.epochs)
    if resumed:
        print(f"resuming {latest_checkpoint(checkpoints)} at epoch {trainer.epoch}, step {trainer.stats.steps} "
              f"(of {trainer.config.train.epochs} epochs)")
    curve = TrainingCurve(out, trainer, heldout=args.heldout, every_windows=args.eval_every,
                          frames=args.eval_frames) \
        if args.heldout and trainer.rank == 0 and trainer.config.train.mode != "zero" else None
    stats = train_run(trainer, out, bags=args.bags, windows=args.windows, data=args.data,
                      max_windows=args.max_windows, on_step=curve.on_step if curve else None)
    if trainer.config.train.mode == "zero":
        print(f"zero-flow baseline checkpoint: {latest_checkpoint(checkpoints)}")
        return 0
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
