"""Evaluation pictures: predicted vs ground-truth BEV flow for a frame, and error by ground-truth speed."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (the backend must be chosen first)
import numpy as np  # noqa: E402

from selfsup_motion_ros.core.bev import GridConfig  # noqa: E402
from selfsup_motion_ros.core.bev_motion import flow_to_rgb  # noqa: E402


def flow_comparison(path: str | Path, *, pred: np.ndarray, gt: np.ndarray, occupied: np.ndarray, valid: np.ndarray,
                    grid: GridConfig, title: str, max_norm_m: float = 10.0) -> None:
    """PNG of one frame: predicted and ground-truth 1.0 s displacement on the non-empty cells (grey = still,
    colour = direction of motion, saturation = length), and the error magnitude.

    Args:
        pred, gt: (H, W, 2) displacement [m]; occupied, valid: (H, W) bool.
    """
    mask = occupied & valid
    extent = (grid.x_range[0], grid.x_range[1], grid.y_range[0], grid.y_range[1])
    error = np.where(mask, np.linalg.norm(pred - gt, axis=-1), np.nan)
    fig, axes = plt.subplots(1, 3, figsize=(15, 5.2), constrained_layout=True)
    for ax, flow, name in ((axes[0], pred, "prediction"), (axes[1], gt, "ground truth")):
        ax.imshow(_motion_view(flow, occupied, max_norm_m=max_norm_m), origin="lower", extent=extent)
        ax.set_title(f"{name}, 1.0 s displacement")
    im = axes[2].imshow(error, origin="lower", extent=extent, cmap="inferno", vmin=0, vmax=max(1.0, max_norm_m / 4))
    axes[2].set_title("L2 error [m] on evaluated cells")
    fig.colorbar(im, ax=axes[2], shrink=0.8)
    for ax in axes:
        ax.set_xlabel("x [m] (forward)")
        ax.set_ylabel("y [m] (left)")
        ax.plot(0, 0, marker=">", color="black", markersize=8)
    fig.suptitle(title)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _motion_view(flow: np.ndarray, occupied: np.ndarray, *, max_norm_m: float,
                 still_m: float = 0.2) -> np.ndarray:
    """(H, W, 3) uint8: empty cells dark, still occupied cells light grey, moving cells coloured by direction with
    saturation by displacement length (so the few moving cells stand out of the static scene)."""
    rgb = flow_to_rgb(flow, max_norm=max_norm_m, valid=occupied)
    still = occupied & (np.linalg.norm(flow, axis=-1) < still_m)
    rgb[still] = 185
    rgb[~occupied] = 35
    return rgb


def error_by_speed(path: str | Path, curves: dict[str, tuple[np.ndarray, np.ndarray]], *, title: str) -> None:
    """PNG: mean 1.0 s error per ground-truth speed bin, one line per method.

    Args:
        curves: method -> (bin centres [m/s] (B,), mean error [m] (B,), NaN for empty bins).
    """
    fig, ax = plt.subplots(figsize=(7, 4.5), constrained_layout=True)
    for name, (centres, errors) in curves.items():
        ax.plot(centres, errors, marker="o", label=name)
    ax.axvline(5.0, color="grey", linestyle=":", label="slow | fast")
    ax.set_xlabel("ground-truth speed [m/s]")
    ax.set_ylabel("mean L2 error at 1.0 s [m]")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def replay_error_chart(path: str | Path, parts: dict[str, dict[str, float]], *,
                       zero_flow: dict[str, float] | None = None) -> None:
    """PNG: mean 1.0 s error of each motion group along a replay (one point per part or pass, in order), with zero
    flow's error on the same frames as dashed lines when given."""
    fig, axes = plt.subplots(1, 3, figsize=(11, 3.8), constrained_layout=True)
    x = np.arange(len(parts))
    for ax, group in zip(axes, ("static", "slow", "fast")):
        ax.plot(x, [m[f"{group}/mean_1.0s"] for m in parts.values()], "o-", label="published")
        if zero_flow is not None:
            ax.axhline(zero_flow[f"{group}/mean_1.0s"], ls="--", color="grey", label="zero flow")
        ax.set_xticks(x, list(parts), rotation=45 if len(parts) > 4 else 0)
        ax.set_title(f"{group} cells")
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("mean L2 error at 1.0 s [m]")
    axes[-1].legend()
    fig.suptitle("published BEV motion along the replay while learning online")
    fig.savefig(path, dpi=90)
    plt.close(fig)
