"""``selfsup-motion results``: the paper's ablation (Tables 2 and 3) beside zero flow and supervised, on held-out
synthetic scenes, into a results page.

Every variant is the base config plus a few overrides, written to OUT/variants/<name>.yaml so that any row can be
reproduced alone with ``selfsup-motion train --config OUT/variants/<name>.yaml ...``. The training bags are labelled
once and shared by all self-supervised variants; held-out bags are only ever evaluated.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import yaml

# name -> (what it is, config overrides); the paper's full method is "mc+pr".
VARIANTS: dict[str, tuple[str, dict]] = {
    "zero": ("zero flow (no learning)", {"train": {"mode": "zero"}}),
    "plain": ("Table 2 exp. 1: plain Chamfer", {"loss": {"masked_chamfer": False, "rigidity_weight": 0.0}}),
    "plain+pr": ("Table 2 exp. 2: + piecewise rigidity", {"loss": {"masked_chamfer": False}}),
    "mc": ("Table 2 exp. 3: masked Chamfer", {"loss": {"rigidity_weight": 0.0}}),
    "mc+smooth": ("Table 2 exp. 4: masked Chamfer + smoothness",
                  {"loss": {"rigidity_weight": 0.0, "smooth_weight": 1.0}}),
    "mc+pr": ("Table 2 exp. 5 / Table 3 full: masked Chamfer + rigidity + temporal (the paper)", {}),
    "mc+pr-l1": ("the full method with the original code's one-directional L1 Chamfer",
                 {"loss": {"chamfer_form": "forward_l1"}}),
    "no-temporal": ("Table 3: past + future frames, no temporal consistency", {"loss": {"temporal_weight": 0.0}}),
    "no-past": ("Table 3: future frames only (+0.5, +1.0 s) + temporal", {"loss": {"frames": [1, 2]}}),
    "no-future2": ("Table 3: past + next frame only (-0.5, +0.5 s) + temporal", {"loss": {"frames": [1, -1]}}),
    "supervised": ("supervised on ground truth (upper bound)", {"train": {"mode": "supervised"}}),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, help="base YAML (e.g. config/cpu_small.yaml)")
    parser.add_argument("--train", nargs="+", required=True, metavar="BAG", help="training bags")
    parser.add_argument("--heldout", nargs="+", required=True, metavar="BAG", help="held-out evaluation bags")
    parser.add_argument("--out", required=True, help="run directory (variants/, runs/, eval/)")
    parser.add_argument("--page", default="docs/results.md", help="the results page to write")
    parser.add_argument("--variants", nargs="+", choices=sorted(VARIANTS), default=list(VARIANTS))


def run(args: argparse.Namespace) -> int:
    from selfsup_motion_ros.commands.options import use_train_threads
    from selfsup_motion_ros.config import load_config
    from selfsup_motion_ros.core.config import merge_mappings
    from selfsup_motion_ros.evaluation.protocol import evaluate_bags
    from selfsup_motion_ros.training.run import CHECKPOINTS, labelled_windows, open_trainer, train_run

    train_bags = [str(b) for b in args.train]
    if set(train_bags) & set(str(b) for b in args.heldout):
        raise ValueError("a bag is both a training and a held-out bag")
    out = Path(args.out)
    base = yaml.safe_load(Path(args.config).read_text()) or {}
    (out / "variants").mkdir(parents=True, exist_ok=True)
    label_config = load_config(args.config)  # every variant trains on the same labelled windows
    checkpoints = []
    for name in args.variants:
        variant = out / "variants" / f"{name}.yaml"
        variant.write_text(yaml.safe_dump(merge_mappings(base, VARIANTS[name][1]), sort_keys=False))
        config = load_config(variant)
        use_train_threads(config)
        run_dir = out / "runs" / name
        print(f"[results] {name}: {VARIANTS[name][0]}")
        trainer = open_trainer(config, run_dir)
        steps_before, started = trainer.stats.steps, time.perf_counter()
        if config.train.mode == "self_supervised":
            train_run(trainer, run_dir, windows=[labelled_windows(bag, label_config, out) for bag in train_bags])
        else:
            train_run(trainer, run_dir, bags=train_bags)
        if trainer.stats.steps > steps_before:  # a rerun that only resumes a finished run keeps the first timing
            (run_dir / "timing.json").write_text(json.dumps({"steps": trainer.stats.steps - steps_before,
                                                             "seconds": time.perf_counter() - started}))
        checkpoints.append(str(run_dir / CHECKPOINTS))
    eval_dir = out / "eval"
    evaluate_bags(dict(zip(args.variants, checkpoints)), args.heldout, out=eval_dir,
                  bag_config=load_config(args.config), bag_topics=True)
    write_page(Path(args.page), eval_dir=eval_dir, variants=args.variants, args=args)
    return 0


def _steps(run_dir: Path) -> int:
    """Training steps of a variant's newest checkpoint (0 before the first)."""
    from selfsup_motion_ros.training.checkpoint import latest_checkpoint, load_checkpoint

    newest = latest_checkpoint(run_dir / "checkpoints")
    return load_checkpoint(newest).step if newest else 0


def write_page(page: Path, *, eval_dir: Path, variants: list[str], args: argparse.Namespace) -> None:
    """The results page: setup, both tables, the training each row got, pictures (copied beside the page, in
    ``<page>/``) and the paper's claims checked."""
    import shutil

    from selfsup_motion_ros.config import load_config
    from selfsup_motion_ros.evaluation.protocol import metrics_table

    metrics = json.loads((eval_dir / "metrics.json").read_text())
    rows = {f"{n}: {VARIANTS[n][0]}": metrics[n] for n in variants}
    pictures = page.with_suffix("")
    pictures.mkdir(parents=True, exist_ok=True)
    shown = [f for f in ["error_by_speed.png", *(f"flow_{n}_0.png" for n in ("mc+pr", "supervised", "plain"))]
             if (eval_dir / f).is_file()]
    for f in shown:
        shutil.copyfile(eval_dir / f, pictures / f)
    config = load_config(args.config)
    budget = ["| variant | steps | training time [s] |", "|---|---|---|"]
    for n in variants:
        timing_file = Path(args.out) / "runs" / n / "timing.json"
        timing = json.loads(timing_file.read_text()) if timing_file.is_file() else {}
        seconds = f"{timing['seconds']:.0f}" if timing else "not recorded"
        budget.append(f"| {n} | {_steps(Path(args.out) / 'runs' / n)} | {seconds} |")
    command = (f"selfsup-motion results --config {args.config} --train {' '.join(args.train)} "
               f"--heldout {' '.join(args.heldout)} --out {args.out} --page {args.page}")
    frames = int(next(iter(metrics.values()))["frames"])
    text = [
        "# Results: the paper's ablation on held-out synthetic scenes", "",
        f"Made by `{command}` (`make results`); every row is a config in `{args.out}/variants/`, trained on "
        f"{', '.join(Path(b).name for b in args.train)} and evaluated on {frames} sweeps of "
        f"{', '.join(Path(b).name for b in args.heldout)} (never used in training). Grid "
        f"{config.grid.width} x {config.grid.height} cells of {config.grid.cell_size} m, STPN width x "
        f"{config.model.width_mult}, batch {config.train.batch_size}, {config.train.epochs} epochs "
        f"(`{args.config}`). What these numbers mean and why some claims fail here: docs/method.md, "
        "\"The results page\".", "",
        "Mean and median L2 error [m] of the 1.0 s displacement on non-empty, valid cells (MotionNet's protocol):", "",
        metrics_table(rows, horizon_s=1.0), "", "At 0.5 s:", "", metrics_table(rows, horizon_s=0.5), "",
        "## The paper's claims, checked on these numbers", "", *claims(metrics), "",
        "## Training each row got", "", *budget, "",
        "## Pictures", "", *(f"![{f}]({pictures.name}/{f})" for f in shown), "",
    ]
    page.write_text("\n".join(text))


def claims(metrics: dict[str, dict[str, float]]) -> list[str]:
    """One line per claim of the paper that these variants can test: holds / does not hold, with the numbers."""
    def mean(name: str, group: str) -> float:
        return metrics[name][f"{group}/mean_1.0s"]

    lines = []

    def check(label: str, holds: bool, detail: str) -> None:
        lines.append(f"- {'holds' if holds else 'does NOT hold'}: {label} ({detail})")

    groups = ("static", "slow", "fast")
    if {"mc+pr", "plain"} <= set(metrics):
        check("the full method beats plain Chamfer in all three groups",
              all(mean("mc+pr", g) < mean("plain", g) for g in groups),
              ", ".join(f"{g} {mean('mc+pr', g):.3f} vs {mean('plain', g):.3f}" for g in groups))
    if {"mc", "plain"} <= set(metrics):
        check("the mask cuts static error by at least half", mean("mc", "static") <= 0.5 * mean("plain", "static"),
              f"{mean('mc', 'static'):.3f} vs {mean('plain', 'static'):.3f}")
    if {"mc+pr", "supervised"} <= set(metrics):
        check("the full method's fast-group mean error is at most 2x the supervised one",
              mean("mc+pr", "fast") <= 2 * mean("supervised", "fast"),
              f"{mean('mc+pr', 'fast'):.3f} vs 2 x {mean('supervised', 'fast'):.3f}")
    if {"mc+pr", "mc+pr-l1"} <= set(metrics):
        check("the paper's symmetric squared Chamfer beats the code's one-directional L1 in at least two of the three "
              "groups", sum(mean("mc+pr", g) < mean("mc+pr-l1", g) for g in groups) >= 2,
              ", ".join(f"{g} {mean('mc+pr', g):.3f} vs {mean('mc+pr-l1', g):.3f}" for g in groups))
    if "zero" in metrics:
        learned = [n for n in metrics if n != "zero"]
        worse = [n for n in learned if not all(mean(n, g) < mean("zero", g) for g in ("slow", "fast"))]
        check("everything learned beats zero flow on moving (slow and fast) cells", not worse,
              "all do" if not worse else f"not: {', '.join(worse)}")
    return lines
