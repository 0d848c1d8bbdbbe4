"""The training curve: training loss and held-out error against windows seen, as JSON lines and a PNG.

Every ``every_windows`` training windows the current weights are evaluated, exactly as ``eval`` would (the one
inference path, ``MotionPredictor``), on a fixed set of held-out ground-truth sweeps, and one line is appended to
OUT/curve.jsonl: windows seen, steps, the mean training loss since the last line, and the mean error per group
at 1.0 s. A resumed run appends to the same file.
"""

from __future__ import annotations

import copy
import json
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from selfsup_motion_ros.data.gt_samples import GT_HORIZONS_S, gt_samples
from selfsup_motion_ros.evaluation.protocol import evaluate, evaluate_checkpoint
from selfsup_motion_ros.inference import InferenceSettings, MotionPredictor
from selfsup_motion_ros.model.metrics import GROUPS
from selfsup_motion_ros.training.trainer import StepResult, Trainer

CURVE_NAME = "curve.jsonl"


class TrainingCurve:
    """Held-out evaluation hook for ``Trainer.fit(on_step=...)``."""

    def __init__(self, out: str | Path, trainer: Trainer, *, heldout: Sequence[str | Path], every_windows: int,
                 frames: int) -> None:
        if every_windows < 1 or frames < 1:
            raise ValueError(f"eval every {every_windows} windows on {frames} frames: both must be >= 1")
        self.path = Path(out) / CURVE_NAME
        self.trainer = trainer
        self.every_windows = every_windows
        all_samples = [s for bag in heldout for s in gt_samples(bag, trainer.config, progress=False)]
        if not all_samples:
            raise ValueError(f"no evaluable sweep in the held-out bags {list(map(str, heldout))}")
        pick = np.linspace(0, len(all_samples) - 1, min(frames, len(all_samples))).round().astype(int)
        self.samples = [all_samples[i] for i in sorted(set(pick))]
        self._losses: list[float] = []
        self._next = (trainer.stats.windows_seen // every_windows + 1) * every_windows
        if not self.path.is_file() or trainer.stats.windows_seen == 0:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            zero = evaluate(lambda s: np.zeros_like(s.displacement), self.samples, horizons_s=GT_HORIZONS_S,
                            static_rule=trainer.config.eval.static_rule)
            self.path.write_text(json.dumps({"zero_flow": {g: _finite(zero[f"{g}/mean_1.0s"]) for g in GROUPS}})
                                 + "\n")
            self.evaluate()

    def on_step(self, result: StepResult) -> None:
        if result.skipped is None:
            self._losses.append(result.losses["total"])
        if self.trainer.stats.windows_seen >= self._next:
            self.evaluate()
            self._next += self.every_windows

    def evaluate(self) -> dict[str, float]:
        """Evaluate the current weights and append a line to the curve."""
        trainer = self.trainer
        precision = "bf16" if trainer.autocast is not None else "fp32"
        predictor = MotionPredictor(copy.deepcopy(trainer.model), config=trainer.config, checkpoint_id="training",
                                    settings=InferenceSettings(precision=precision, device=trainer.device))
        metrics = evaluate_checkpoint(predictor, self.samples, static_rule=trainer.config.eval.static_rule)
        line = {"windows_seen": trainer.stats.windows_seen, "steps": trainer.stats.steps,
                "train_loss": float(np.mean(self._losses)) if self._losses else None,
                **{f"{g}_mean_1.0s": _finite(metrics[f"{g}/mean_1.0s"]) for g in GROUPS},
                "frames": int(metrics["frames"])}
        self._losses = []
        with self.path.open("a") as f:
            f.write(json.dumps(line) + "\n")
        return line

    def plot(self) -> Path:
        return plot_curve(self.path, self.path.with_suffix(".png"))


LOG_FLOOR_M = 1e-3  # lower end of the held-out error axis [m]


def _finite(value: float) -> float | None:
    return value if math.isfinite(value) else None


def read_curve(path: str | Path) -> tuple[list[dict], dict[str, float | None]]:
    """(evaluation lines, zero-flow mean error per group on the same held-out sweeps) of a curve file."""
    lines = [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]
    zero = next((line["zero_flow"] for line in lines if "zero_flow" in line), {})
    return [line for line in lines if "zero_flow" not in line], zero


def plot_curve(path: str | Path, png: str | Path) -> Path:
    """Training loss and held-out mean error per group (with zero flow's, dotted) against windows seen, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows, zero_flow = read_curve(path)
    seen = [r["windows_seen"] for r in rows]
    fig, (ax_loss, ax_err) = plt.subplots(1, 2, figsize=(11, 4))
    losses = [(r["windows_seen"], r["train_loss"]) for r in rows if r["train_loss"] is not None]
    if losses:
        ax_loss.plot(*zip(*losses), marker=".")
    ax_loss.set(xlabel="windows seen", ylabel="training loss (mean since last point)", title="training loss")
    for group in GROUPS:
        ax_err.plot(seen, [r[f"{group}_mean_1.0s"] if r[f"{group}_mean_1.0s"] is not None else np.nan
                           for r in rows], marker=".", label=group)
        # Zero flow's static error is 0 (up to rounding): a line there would stretch the log axis over decades.
        if zero_flow.get(group) is not None and zero_flow[group] >= LOG_FLOOR_M:
            ax_err.axhline(zero_flow[group], linestyle=":", color=ax_err.lines[-1].get_color(),
                           label=f"{group}, zero flow")
    ax_err.set(xlabel="windows seen", ylabel="mean error at 1.0 s [m]", title="held-out error", yscale="log")
    ax_err.set_ylim(bottom=max(ax_err.get_ylim()[0], LOG_FLOOR_M))
    ax_err.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(png, dpi=100)
    plt.close(fig)
    return Path(png)


def ladder_rows(curves: dict[str, str | Path], *, windows_seen: int) -> tuple[str, dict[str, dict]]:
    """Markdown table of several runs' held-out error at the last evaluation at or before ``windows_seen``, with
    zero flow on the same sweeps (from the first curve); and the rows as data."""
    rows: dict[str, dict] = {}
    zero: dict = {}
    for name, path in curves.items():
        lines, zero_flow = read_curve(path)
        zero = zero or zero_flow
        upto = [line for line in lines if line["windows_seen"] <= windows_seen]
        if upto:
            rows[name] = upto[-1]
    head = "| run | windows seen | static mean | slow mean | fast mean |\n|---|---|---|---|---|"
    body = [f"| zero flow | - | {_cell(zero.get('static'))} | {_cell(zero.get('slow'))} | {_cell(zero.get('fast'))} |"]
    for name, r in rows.items():
        body.append(f"| {name} | {r['windows_seen']} | " + " | ".join(_cell(r[f"{g}_mean_1.0s"]) for g in GROUPS)
                    + " |")
    return "\n".join([head, *body]), rows


def _cell(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.3f}"


def plot_ladder(curves: dict[str, str | Path], png: str | Path) -> Path:
    """Held-out mean error per group against windows seen, one line per run, zero flow dotted."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(GROUPS), figsize=(14, 4))
    for name, path in curves.items():
        lines, zero = read_curve(path)
        for ax, group in zip(axes, GROUPS):
            ax.plot([r["windows_seen"] for r in lines],
                    [np.nan if r[f"{group}_mean_1.0s"] is None else r[f"{group}_mean_1.0s"] for r in lines],
                    marker=".", label=name)
    for ax, group in zip(axes, GROUPS):
        if zero.get(group) is not None:
            ax.axhline(zero[group], linestyle=":", color="k", label="zero flow")
        ax.set(title=f"{group} cells", xlabel="windows seen", ylabel="mean error at 1.0 s [m]")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(png, dpi=100)
    plt.close(fig)
    return Path(png)
