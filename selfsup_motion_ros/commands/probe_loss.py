"""``selfsup-motion probe-loss``: does the self-supervised loss's optimum point at the true motion?

Fits a free flow field (one displacement per cell, no network) to the loss of prepared windows (``selfsup-motion
dataset``), started at zero flow or at the true motion, and prints its 1.0 s error per group beside zero flow's
(``training.loss_probe``). Loss settings come from --config and --set, e.g. ``--set loss.chamfer_max_distance=0``.
With --network it trains a fresh network on the same windows instead (with the config's crops and augmentation):
can the network fit what the loss asks, e.g. ``--network --set train.augment=true`` against ``=false``?
"""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", nargs="+", required=True, metavar="DIR", help="prepared data sets (shards)")
    parser.add_argument("--config", help="YAML config (default: built-in defaults)")
    parser.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                        help="override one config value (YAML value; repeatable)")
    parser.add_argument("--windows", type=int, default=8, help="windows, spread evenly over the data set (default 8)")
    parser.add_argument("--start", choices=("zero", "truth"), default="zero", help="initial flow field")
    parser.add_argument("--steps", type=int, default=300, help="Adam steps (default 300)")
    parser.add_argument("--lr", type=float, default=0.05, help="Adam learning rate of the free field (default 0.05)")
    parser.add_argument("--network", action="store_true",
                        help="train a fresh network of the config on the windows for --steps steps (the config's "
                             "optimiser, crops and augmentation) instead of fitting a free field")


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from selfsup_motion_ros.commands.options import set_overrides, use_train_threads
    from selfsup_motion_ros.config import load_config
    from selfsup_motion_ros.training.loss_probe import probe_loss, probe_network
    from selfsup_motion_ros.training.samples import SampleDataset

    if args.windows < 1:
        raise ValueError(f"--windows must be >= 1, got {args.windows}")
    config = load_config(args.config, overrides=set_overrides(args.set))
    use_train_threads(config)
    dataset = SampleDataset(args.data)
    try:
        picks = np.linspace(0, len(dataset) - 1, min(args.windows, len(dataset))).round().astype(int)
        samples = dataset.load(picks)
        result = (probe_network(samples, config, steps=args.steps) if args.network else
                  probe_loss(samples, config, start=args.start, steps=args.steps, lr=args.lr))
    finally:
        dataset.close()
    before, after = result["loss"]
    start = "first step" if args.network else f"{args.start} start"
    print(f"loss ({config.loss.chamfer_form}, clip {config.loss.chamfer_max_distance} m, labels "
          f"{config.train.labels}): {before['total']:.3f} at the {start} -> {after['total']:.3f} "
          f"after {args.steps} steps ({', '.join(f'{k} {v:.3f}' for k, v in after.items() if k != 'total')})")
    fitted = "network" if args.network else "loss optimum"
    print(f"{'group':8} {'cells':>7} {'zero flow':>10} {fitted:>13}   (1.0 s mean error [m], "
          f"{len(picks)} windows)")
    for group, cells in result["cells"].items():
        print(f"{group:8} {cells:7d} {result['zero'][group]:10.3f} {result['fit'][group]:13.3f}")
    return 0
