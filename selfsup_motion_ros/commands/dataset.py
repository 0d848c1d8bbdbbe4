"""``selfsup-motion dataset --seeds 1-60 --duration 12 --out DIR``: a training data set of synthetic scenes.

Each scene seed is simulated with the scene mix (traffic density, pedestrians to fast cars, ego cruising, turning
and stopping), labelled, given oracle labels and ground truth, and written as one sample shard in DIR/shards/.
``--bags BAG ...`` shards recorded bags with ground truth instead (converted nuScenes, a simulated bag of another
rig): the oracle-label and supervised rows on a rig's own data. Rerunning the same command resumes an interrupted
run. ``train --data DIR`` trains on it.
"""

from __future__ import annotations

import argparse

from selfsup_motion_ros.commands.options import add_preset_option


def parse_seeds(text: str) -> list[int]:
    """``"1-60"``, ``"1,2,5-7"`` -> sorted distinct seeds; ValueError naming the text otherwise."""
    seeds: set[int] = set()
    for part in text.split(","):
        part = part.strip()
        lo, dash, hi = part.partition("-")
        if not lo.isdigit() or (dash and (not hi.isdigit() or int(hi) < int(lo))):
            raise ValueError(f"seeds must look like 1-60 or 1,2,5-7 (non-negative, ascending), got {text!r}")
        seeds.update(range(int(lo), int(hi or lo) + 1))
    return sorted(seeds)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--seeds", help="scene seeds, e.g. 1-60 or 1,2,5-7 (held-out seeds are 101-104 and 1001+; "
                                        "keep them out)")
    source.add_argument("--bags", nargs="+", metavar="BAG", help="recorded bags with ground truth, one shard each "
                                                                  "(the config's topics; --duration and the scene "
                                                                  "mix do not apply)")
    parser.add_argument("--duration", type=float, help="scene length [s] (default 12)")
    parser.add_argument("--out", required=True, help="data set directory (shards/, dataset.json)")
    parser.add_argument("--config", help="YAML config (sim, labels, grid, topics; default config/dataset.yaml "
                                         "values are a good start)")
    parser.add_argument("--workers", type=int, help="simulator processes per scene (default 1)")
    parser.add_argument("--no-mix", action="store_true", help="every scene with the config's sim section as is")
    parser.add_argument("--keep-bags", action="store_true", help="keep each scene's bag in DIR/bags/")
    add_preset_option(parser)


def run(args: argparse.Namespace) -> int:
    from selfsup_motion_ros.config import load_config
    from selfsup_motion_ros.sim.mix import SceneMix
    from selfsup_motion_ros.training.prepare import prepare_bags, prepare_dataset

    config = load_config(args.config, presets=args.preset)
    if args.bags:
        simulation = [name for name, given in (("--duration", args.duration is not None),
                                               ("--workers", args.workers is not None),
                                               ("--no-mix", args.no_mix), ("--keep-bags", args.keep_bags)) if given]
        if simulation:
            raise ValueError(f"{', '.join(simulation)}: for simulated scenes (--seeds), not for --bags")
        scenes = prepare_bags(args.out, bags=args.bags, config=config)
    else:
        seeds = parse_seeds(args.seeds)
        duration = 12.0 if args.duration is None else args.duration
        if duration <= 2.0:
            raise ValueError(f"--duration must be > 2 s (a window spans 2 s), got {duration}")
        workers = 1 if args.workers is None else args.workers
        scenes = prepare_dataset(args.out, seeds=seeds, duration_s=duration, config=config,
                                 mix=None if args.no_mix else SceneMix(), workers=workers, keep_bags=args.keep_bags)
    made = [s for s in scenes if not s.reused]
    print(f"data set {args.out}: {sum(s.windows for s in scenes)} windows from {len(scenes)} scenes "
          f"({len(made)} made now, {len(scenes) - len(made)} reused; "
          f"{sum(s.skipped_windows for s in scenes)} windows without ground truth to 1 s left out)")
    return 0
