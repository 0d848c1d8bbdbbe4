"""MotionNet's evaluation protocol on BEV arrays (used by every method of the paper's Table 1).

Cells count when they are non-empty (>= 1 point of the current sweep), have valid ground truth and lie >= 8 cells from
the border. Error = L2 norm of the displacement error at 1.0 s (and 0.5 s). Groups by the ground truth:
static (displacement <= 0.01 m at every future step; option ``paper_code``: <= 0.1 m at 0.5 s and 1.0 s),
slow (not static, |GT 1 s| < 5 m), fast (5 <= |GT 1 s| < 20 m). Mean and median error per group.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from selfsup_motion_ros.core.types import horizon_index

GROUPS = ("static", "slow", "fast")
STATIC_RULES = ("all_steps", "paper_code")
EVAL_HORIZONS_S = (1.0, 0.5)
BORDER_CELLS = 8
SLOW_MAX_M = 5.0
FAST_MAX_M = 20.0


def _array(value, name: str) -> np.ndarray:
    """numpy float/bool array of a numpy array or torch tensor."""
    if hasattr(value, "detach"):
        value = value.detach().cpu().numpy()
    out = np.asarray(value)
    if out.dtype == object:
        raise ValueError(f"{name} must be a numeric array, got dtype object")
    return out


def flow_at_horizon(flow: np.ndarray, horizons_s: Sequence[float], horizon_s: float) -> np.ndarray:
    """(2, H, W) displacement at ``horizon_s`` from a (K, 2, H, W) prediction at ``horizons_s``.

    A missing horizon is extrapolated linearly (constant velocity) from the nearest predicted horizon of the same
    sign, as the paper does for ablation models that predict only +0.5 s.
    """
    flow = _array(flow, "flow")
    if flow.ndim != 4 or flow.shape[1] != 2 or flow.shape[0] != len(horizons_s):
        raise ValueError(f"flow must be ({len(horizons_s)}, 2, H, W) for horizons {tuple(horizons_s)}, "
                         f"got {flow.shape}")
    exact = horizon_index(horizons_s, horizon_s)
    if exact is not None:
        return flow[exact]
    same_sign = [i for i, h in enumerate(horizons_s) if h * horizon_s > 0]
    if not same_sign:
        raise ValueError(f"no predicted horizon {tuple(horizons_s)} to extrapolate {horizon_s} s from")
    nearest = min(same_sign, key=lambda i: abs(horizons_s[i] - horizon_s))
    return flow[nearest] * (horizon_s / horizons_s[nearest])


def motion_groups(gt: np.ndarray, gt_horizons_s: Sequence[float], *, static_rule: str = "all_steps"
                  ) -> dict[str, np.ndarray]:
    """(H, W) bool mask of each group (static, slow, fast) from (S, 2, H, W) ground-truth displacement.

    Args:
        gt: (S, 2, H, W) displacement [m] at ``gt_horizons_s`` (must include 1.0 s; 0.5 s for ``paper_code``).
        static_rule: ``all_steps`` (MotionNet: <= 0.01 m at every future step) or ``paper_code`` (<= 0.1 m at both
            0.5 s and 1.0 s).
    """
    if static_rule not in STATIC_RULES:
        raise ValueError(f"static_rule must be one of {STATIC_RULES}, got {static_rule!r}")
    norms = np.linalg.norm(gt, axis=1)
    at_1s = horizon_index(gt_horizons_s, 1.0)
    if at_1s is None:
        raise ValueError(f"ground truth needs the 1.0 s horizon, has {tuple(gt_horizons_s)}")
    if static_rule == "all_steps":
        future = [i for i, h in enumerate(gt_horizons_s) if h > 0]
        static = (norms[future] <= 0.01).all(axis=0)
    else:
        at_05s = horizon_index(gt_horizons_s, 0.5)
        if at_05s is None:
            raise ValueError(f"static_rule 'paper_code' needs the 0.5 s horizon, has {tuple(gt_horizons_s)}")
        static = (norms[at_05s] <= 0.1) & (norms[at_1s] <= 0.1)
    speed = norms[at_1s]
    slow = ~static & (speed < SLOW_MAX_M)
    fast = ~static & (speed >= SLOW_MAX_M) & (speed < FAST_MAX_M)
    return {"static": static, "slow": slow, "fast": fast}


def evaluated_cells(occupied: np.ndarray, valid: np.ndarray, *, border: int = BORDER_CELLS) -> np.ndarray:
    """(H, W) bool: non-empty, valid cells at least ``border`` cells from every edge."""
    if occupied.shape != valid.shape or occupied.ndim != 2:
        raise ValueError(f"occupied and valid must both be (H, W), got {occupied.shape} and {valid.shape}")
    if border < 0 or 2 * border >= min(occupied.shape):
        raise ValueError(f"border must be in [0, {min(occupied.shape) // 2}) cells, got {border}")
    inner = np.zeros(occupied.shape, dtype=bool)
    inner[border:occupied.shape[0] - border, border:occupied.shape[1] - border] = True
    return occupied.astype(bool) & valid.astype(bool) & inner


def frame_errors(*, pred: np.ndarray, pred_horizons_s: Sequence[float], gt: np.ndarray,
                 gt_horizons_s: Sequence[float], occupied: np.ndarray, valid: np.ndarray,
                 static_rule: str = "all_steps", border: int = BORDER_CELLS,
                 horizons_s: Sequence[float] = EVAL_HORIZONS_S) -> dict[tuple[str, float], np.ndarray]:
    """L2 displacement errors [m] of one frame's evaluated cells, per (group, horizon).

    Args:
        pred: (K, 2, H, W) predicted displacement at ``pred_horizons_s``; gt: (S, 2, H, W) at ``gt_horizons_s``.
        occupied: (H, W) bool non-empty cells; valid: (H, W) bool cells with valid ground truth.
    """
    pred, gt = _array(pred, "pred"), _array(gt, "gt")
    occupied, valid = _array(occupied, "occupied"), _array(valid, "valid")
    if gt.ndim != 4 or gt.shape[1] != 2 or gt.shape[0] != len(gt_horizons_s):
        raise ValueError(f"gt must be ({len(gt_horizons_s)}, 2, H, W) for horizons {tuple(gt_horizons_s)}, "
                         f"got {gt.shape}")
    if pred.shape[2:] != gt.shape[2:] or occupied.shape != gt.shape[2:]:
        raise ValueError(f"pred {pred.shape}, gt {gt.shape} and occupied {occupied.shape} must share (H, W)")
    cells = evaluated_cells(occupied, valid, border=border) & np.isfinite(gt).all(axis=(0, 1))
    groups = motion_groups(np.where(np.isfinite(gt), gt, 0.0), gt_horizons_s, static_rule=static_rule)
    out = {}
    for horizon in horizons_s:
        at = horizon_index(gt_horizons_s, horizon)
        if at is None:
            raise ValueError(f"ground truth lacks the evaluated horizon {horizon} s, has {tuple(gt_horizons_s)}")
        error = np.linalg.norm(flow_at_horizon(pred, pred_horizons_s, horizon) - gt[at], axis=0)
        for name, mask in groups.items():
            out[(name, horizon)] = error[cells & mask].astype(np.float64)
    return out


class MotionMetrics:
    """Accumulates per-cell errors over frames (concatenated, so means and medians are exact).

    Args (keyword-only): static_rule, border, horizons_s as in ``frame_errors``.
    """

    def __init__(self, *, static_rule: str = "all_steps", border: int = BORDER_CELLS,
                 horizons_s: Sequence[float] = EVAL_HORIZONS_S) -> None:
        if static_rule not in STATIC_RULES:
            raise ValueError(f"static_rule must be one of {STATIC_RULES}, got {static_rule!r}")
        self.static_rule = static_rule
        self.border = border
        self.horizons_s = tuple(horizons_s)
        self._errors: dict[tuple[str, float], list[np.ndarray]] = {
            (g, h): [] for g in GROUPS for h in self.horizons_s}
        self.frames = 0
        self.stamps: list[int] = []

    def update(self, *, pred: np.ndarray, pred_horizons_s: Sequence[float], gt: np.ndarray,
               gt_horizons_s: Sequence[float], occupied: np.ndarray, valid: np.ndarray, stamp_ns: int = -1) -> None:
        """Add one frame; arguments as in ``frame_errors`` (``stamp_ns`` names the frame for paired tests)."""
        errors = frame_errors(pred=pred, pred_horizons_s=pred_horizons_s, gt=gt, gt_horizons_s=gt_horizons_s,
                              occupied=occupied, valid=valid, static_rule=self.static_rule, border=self.border,
                              horizons_s=self.horizons_s)
        for key, values in errors.items():
            self._errors[key].append(values)
        self.frames += 1
        self.stamps.append(int(stamp_ns))

    def frame_means(self, group: str, horizon_s: float = 1.0) -> np.ndarray:
        """(F,) mean error [m] of each frame's cells of ``group`` (NaN where the frame has none), in frame order."""
        return np.array([v.mean() if len(v) else np.nan for v in self._errors[(group, horizon_s)]])

    def compute(self) -> dict[str, float]:
        """``{group}/mean_{h}s``, ``{group}/median_{h}s`` [m] and ``{group}/cells`` (NaN means for empty groups)."""
        out: dict[str, float] = {"frames": float(self.frames)}
        for group in GROUPS:
            for horizon in self.horizons_s:
                chunks = self._errors[(group, horizon)]
                values = np.concatenate(chunks) if chunks else np.zeros(0)
                out[f"{group}/mean_{horizon:.1f}s"] = float(values.mean()) if len(values) else float("nan")
                out[f"{group}/median_{horizon:.1f}s"] = float(np.median(values)) if len(values) else float("nan")
                out[f"{group}/cells"] = float(len(values))
        return out


def paired_bootstrap(a: np.ndarray, b: np.ndarray, *, rounds: int = 2000, level: float = 0.95,
                     seed: int = 0) -> tuple[float, float, float, int]:
    """Mean of the paired per-frame difference b - a and its bootstrap ``level`` interval (frames resampled).

    Args:
        a, b: (F,) per-frame values of the same frames (NaN frames are left out of both).

    Returns:
        (mean difference, low, high, frames used); NaNs when fewer than 2 frames pair up.
    """
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"paired values must be two (F,) arrays of one length, got {a.shape} and {b.shape}")
    diff = (b - a)[np.isfinite(a) & np.isfinite(b)]
    if len(diff) < 2:
        return float("nan"), float("nan"), float("nan"), len(diff)
    rng = np.random.default_rng(seed)
    means = diff[rng.integers(0, len(diff), (rounds, len(diff)))].mean(axis=1)
    tail = (1 - level) / 2 * 100
    low, high = np.percentile(means, [tail, 100 - tail])
    return float(diff.mean()), float(low), float(high), len(diff)


def compare_verdict(a: np.ndarray, b: np.ndarray, **kwargs) -> tuple[str, tuple[float, float, float, int]]:
    """``better`` / ``worse`` when the interval of b - a lies below / above 0, else ``no significant change``."""
    stats = paired_bootstrap(a, b, **kwargs)
    _, low, high, _ = stats
    if np.isfinite(high) and high < 0:
        return "better", stats
    if np.isfinite(low) and low > 0:
        return "worse", stats
    return "no significant change", stats
