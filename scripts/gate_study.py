"""Which self-supervised loss terms follow which error: every candidate checkpoint of an online run, scored as the
trainer's review scores it (each loss term on the run's held-back windows, one batch) and evaluated against the
ground truth of the adaptation bag (MotionNet's protocol, 1.0 s), each as its change from the starting checkpoint;
the correlation of the two across candidates, and a picture.

The run must keep every candidate (the trainer keeps ``train.keep_checkpoints``, 3 by default):

    printf 'train:\\n  keep_checkpoints: 200\\n' > keep.yaml
    selfsup-motion demo --preset rig-c --preset keep.yaml --out runs/demo-study
    python scripts/gate_study.py bags/generated/heldout-101-rig-c runs/demo-study [RUN ...] --preset rig-c \\
        --picture docs/results/gate_terms_vs_error.png
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np
import torch

from selfsup_motion_ros.config import load_config
from selfsup_motion_ros.evaluation.protocol import evaluate_bags
from selfsup_motion_ros.labels.window import LabelledWindow
from selfsup_motion_ros.launch_description import read_launch_file
from selfsup_motion_ros.model.metrics import GROUPS
from selfsup_motion_ros.training.checkpoint import list_checkpoints, load_checkpoint
from selfsup_motion_ros.training.replay_buffer import ReplayBuffer
from selfsup_motion_ros.training.run import fine_tuning_config
from selfsup_motion_ros.training.trainer import Trainer

TERMS = ("chamfer", "static", "rigidity", "temporal", "registration", "total")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("bag", type=Path, help="the adaptation bag, with ground truth")
    parser.add_argument("runs", type=Path, nargs="+",
                        help="demo run directories (config.yaml, replay.sqlite, checkpoints/) on that bag")
    parser.add_argument("--preset", action="append", default=[], help="the bag's presets (its rig)")
    parser.add_argument("--init", type=Path, default=Path("models/cpu-small"),
                        help="the checkpoint adaptation started from")
    parser.add_argument("--launch-file", default="launch/online.launch.yaml", help="the trainer's parameters")
    parser.add_argument("--picture", type=Path, help="write the scatter plots here")
    args = parser.parse_args()
    torch.set_num_threads(2)

    start = load_checkpoint(args.init)
    trainer_params = read_launch_file(args.launch_file).node("trainer").parameters
    candidates = {run: [path for _, path in list_checkpoints(run / "checkpoints")] for run in args.runs}
    named = {"start": args.init} | {f"{run.name}/{path.stem}": path for run, paths in candidates.items()
                                    for path in paths}
    with tempfile.TemporaryDirectory() as out:  # MotionNet's protocol, as `selfsup-motion eval` runs it
        evaluate_bags(named, [args.bag], out=Path(out), bag_config=load_config(presets=args.preset),
                      bag_topics=True, pictures=0)
        metrics = json.loads((Path(out) / "metrics.json").read_text())
    errors = {name: np.array([metrics[name][f"{g}/mean_1.0s"] for g in GROUPS]) for name in named}

    d_score, d_error, run_of = [], [], []
    for run, paths in candidates.items():
        config = fine_tuning_config(load_config(run / "config.yaml"), start_config=start.config,
                                    registration_scale=float(trainer_params.get("registration_scale", 1.0)),
                                    state_scale=float(trainer_params.get("state_scale", 1.0)))
        with ReplayBuffer(str(run / "replay.sqlite"), readonly=True) as buffer:
            held_back = [LabelledWindow.from_bytes(item.payload)
                         for item in buffer.newest_held_back(10_000, every=config.promotion.held_back_every)]
        states = [start.model_state] + [load_checkpoint(path).model_state for path in paths]
        scores = np.array(Trainer(config, state_head_trained=True).score(held_back, states, terms=TERMS))
        run_error = np.array([errors[f"{run.name}/{path.stem}"] for path in paths]) - errors["start"]
        print(f"\n{run}: {len(held_back)} held-back windows, {len(paths)} candidates; change from the start "
              f"(mean error [m] at 1.0 s; loss terms on the held-back windows)\n")
        print("| candidate | " + " | ".join(f"{g} error" for g in GROUPS) + " | " + " | ".join(TERMS) + " |")
        print("|---" * (1 + len(GROUPS) + len(TERMS)) + "|")
        for path, de, ds in zip(paths, run_error, scores[1:] - scores[0]):
            print(f"| {path.stem} | " + " | ".join(f"{v:+.3f}" for v in de) + " | "
                  + " | ".join(f"{v:+.3f}" for v in ds) + " |")
        d_score.append(scores[1:] - scores[0])
        d_error.append(run_error)
        run_of += [run.name] * len(paths)
    d_score, d_error = np.concatenate(d_score), np.concatenate(d_error)
    print(f"\nCorrelation across the {len(run_of)} candidates of {len(args.runs)} run(s) (Pearson):\n")
    print("| term | " + " | ".join(f"{g} error" for g in GROUPS) + " |")
    print("|---" * (1 + len(GROUPS)) + "|")
    for j, term in enumerate(TERMS):
        r = [np.corrcoef(d_score[:, j], d_error[:, i])[0, 1] for i in range(len(GROUPS))]
        print(f"| {term} | " + " | ".join(f"{v:+.2f}" for v in r) + " |")
    if args.picture:
        _picture(args.picture, d_score, d_error, np.array(run_of))


def _picture(path: Path, d_score: np.ndarray, d_error: np.ndarray, run_of: np.ndarray) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pairs = (("chamfer", "fast"), ("chamfer", "slow"), ("rigidity", "static"), ("chamfer", "static"))
    fig, axes = plt.subplots(1, len(pairs), figsize=(4.2 * len(pairs), 3.8))
    for ax, (term, group) in zip(axes, pairs):
        x, y = d_score[:, TERMS.index(term)], d_error[:, GROUPS.index(group)]
        ax.axhline(0, color="0.7", lw=0.8)
        ax.axvline(0, color="0.7", lw=0.8)
        for run in dict.fromkeys(run_of):
            ax.scatter(x[run_of == run], y[run_of == run], s=18, label=run)
        ax.set_xlabel(f"{term} term: change on held-back windows")
        ax.set_ylabel(f"{group} cells: change of mean error [m]")
        ax.set_title(f"{term} against {group} error: r = {np.corrcoef(x, y)[0, 1]:+.2f}", fontsize=10)
    axes[0].legend(fontsize=8)
    fig.suptitle("every candidate of the online runs against the starting checkpoint (lower left: better in both)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    main()
