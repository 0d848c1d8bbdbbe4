"""Training losses: the paper's self-supervised losses (section 3) and a supervised upper-bound loss.

Points of a batch of windows are flat tensors with a ``batch`` id per point (window b). Every point of frame 0 (the
current sweep) takes the displacement of its BEV cell (``gather_point_flow``); vertical motion is zero. Per-window
terms are averaged over the windows that have the points a term needs.

Functional core: ``chamfer_distance``, ``static_loss``, ``rigidity_loss``, ``temporal_consistency_loss``,
``smoothness_loss``, ``registration_loss``, ``state_loss`` (with ``pseudo_cell_states``), ``supervised_motion_loss``;
module wrappers ``SelfSupervisedLoss`` and ``SupervisedMotionLoss``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from selfsup_motion_ros.core.types import horizon_index
from selfsup_motion_ros.model.config import REGISTRATION_NORMS, LossConfig
from selfsup_motion_ros.model.neighbours import knn_indices, nearest_neighbours


def _zero(like: torch.Tensor) -> torch.Tensor:
    """A zero that keeps ``like``'s graph, for terms with nothing to measure."""
    return like.sum() * 0.0


def window_mean(values: torch.Tensor, batch: torch.Tensor, num_windows: int) -> torch.Tensor:
    """Mean over windows (those with >= 1 value) of each window's mean of ``values`` (N,)."""
    if values.numel() == 0:
        return _zero(values)
    sums = values.new_zeros(num_windows).index_add(0, batch, values)
    counts = values.new_zeros(num_windows).index_add(0, batch, torch.ones_like(values))
    present = counts > 0
    return (sums[present] / counts[present]).mean()


def _window_sum(values: torch.Tensor, batch: torch.Tensor, num_windows: int) -> torch.Tensor:
    """Mean over windows (those with >= 1 value) of each window's sum of ``values`` (N,)."""
    if values.numel() == 0:
        return _zero(values)
    sums = values.new_zeros(num_windows).index_add(0, batch, values)
    present = torch.bincount(batch, minlength=num_windows) > 0
    return sums[present].mean()


def _max_id(batch: torch.Tensor) -> int:
    return int(batch.max()) if batch.numel() else -1


def _check_flows(flows: torch.Tensor, num_points: int) -> None:
    if flows.ndim != 3 or flows.shape[1] != num_points or flows.shape[2] != 2:
        raise ValueError(f"flows must be (K, {num_points}, 2) displacement per horizon and point, "
                         f"got {tuple(flows.shape)}")


def gather_point_flow(flow: torch.Tensor, *, batch: torch.Tensor, cells: torch.Tensor) -> torch.Tensor:
    """Each point's displacement: the flow of its BEV cell.

    Args:
        flow: (B, K, 2, H, W) displacement [m] per horizon and cell.
        batch: (N,) int64 window of each point; cells: (N,) int64 linear cell row * W + col.

    Returns:
        (K, N, 2) displacement (x, y) [m] of every point at each horizon.
    """
    if flow.ndim != 5 or flow.shape[2] != 2:
        raise ValueError(f"flow must be (B, K, 2, H, W), got {tuple(flow.shape)}")
    if batch.shape != cells.shape or batch.ndim != 1:
        raise ValueError(f"batch and cells must both be (N,), got {tuple(batch.shape)} and {tuple(cells.shape)}")
    b, k, _, h, w = flow.shape
    if cells.numel() and (int(cells.min()) < 0 or int(cells.max()) >= h * w):
        raise ValueError(f"cells must lie in [0, {h * w}), got [{int(cells.min())}, {int(cells.max())}]")
    per_cell = flow.reshape(b, k, 2, h * w)
    return per_cell[batch, :, :, cells].permute(1, 0, 2)


def chamfer_distance(source: torch.Tensor, target: torch.Tensor, *, source_batch: torch.Tensor | None = None,
                     target_batch: torch.Tensor | None = None, num_windows: int | None = None,
                     form: str = "symmetric_squared", reduction: str = "mean",
                     max_distance: float = 0.0) -> torch.Tensor:
    """Chamfer distance between moved source points and target points, per window, averaged over windows.

    Args:
        source: (M, 3) source points moved by the predicted flow [m]; target: (N, 3) points of the target frame.
        source_batch, target_batch: (M,), (N,) window ids (both or neither); windows missing either set are skipped.
        form: ``symmetric_squared`` — paper Eq. 1, squared Euclidean distance to the nearest point in both
            directions; ``forward_l1`` — original code, source -> target only, L1 distance (L1 nearest neighbour),
            source z set to 0.
        reduction: ``mean`` (each direction averaged over its points) or ``sum`` (Eq. 1 literally).
        max_distance: > 0 clips every nearest-neighbour distance at this many metres (a pair farther apart adds a
            constant and no gradient): points with no true counterpart (occluded, entering or leaving the view,
            falsely dynamic) otherwise dominate a squared sum. 0 = no clipping (Eq. 1).

    Returns:
        scalar loss [m^2 for symmetric_squared, m for forward_l1].
    """
    if source.ndim != 2 or source.shape[1] != 3 or target.ndim != 2 or target.shape[1] != 3:
        raise ValueError(f"source and target must be (M, 3) and (N, 3), got {tuple(source.shape)} and "
                         f"{tuple(target.shape)}")
    if form not in ("symmetric_squared", "forward_l1"):
        raise ValueError(f"form must be 'symmetric_squared' or 'forward_l1', got {form!r}")
    if reduction not in ("mean", "sum"):
        raise ValueError(f"reduction must be 'mean' or 'sum', got {reduction!r}")
    if not max_distance >= 0:
        raise ValueError(f"max_distance must be >= 0 m, got {max_distance}")
    if source_batch is None and target_batch is None:
        source_batch = torch.zeros(len(source), dtype=torch.long, device=source.device)
        target_batch = torch.zeros(len(target), dtype=torch.long, device=target.device)
        num_windows = 1
    elif source_batch is None or target_batch is None:
        raise ValueError("give both source_batch and target_batch, or neither")
    if num_windows is None:
        num_windows = max(_max_id(source_batch), _max_id(target_batch), 0) + 1
    with_source = torch.bincount(source_batch, minlength=num_windows) > 0
    with_target = torch.bincount(target_batch, minlength=num_windows) > 0
    if not bool((with_source & with_target).any()):
        return _zero(source) + _zero(target)
    reduce = window_mean if reduction == "mean" else _window_sum
    # Clipped, a pair farther apart than max_distance only adds the constant and no gradient: the search stops
    # there, and a point with no neighbour that near takes the constant.
    bound = max_distance if max_distance > 0 else math.inf
    has_target = with_target[source_batch]
    if form == "forward_l1":
        flat = torch.cat([source[:, :2], source.new_zeros(len(source), 1)], dim=1)
        near, found = nearest_neighbours(flat, target, p=1.0, query_batch=source_batch, reference_batch=target_batch,
                                         num_windows=num_windows, max_distance=bound)
        dist = (flat - near).abs().sum(dim=1)
        if max_distance > 0:
            dist = torch.where(found, dist.clamp(max=max_distance), max_distance)
        return reduce(dist[has_target], source_batch[has_target], num_windows)
    has_source = with_source[target_batch]
    near_t, found_s = nearest_neighbours(source, target, query_batch=source_batch, reference_batch=target_batch,
                                         num_windows=num_windows, max_distance=bound)
    near_s, found_t = nearest_neighbours(target, source, query_batch=target_batch, reference_batch=source_batch,
                                         num_windows=num_windows, max_distance=bound)
    forward = ((source - near_t) ** 2).sum(dim=1)
    backward = ((target - near_s) ** 2).sum(dim=1)
    if max_distance > 0:
        clip = max_distance ** 2
        forward = torch.where(found_s, forward.clamp(max=clip), clip)
        backward = torch.where(found_t, backward.clamp(max=clip), clip)
    return (reduce(forward[has_target], source_batch[has_target], num_windows)
            + reduce(backward[has_source], target_batch[has_source], num_windows))


def static_loss(flows: torch.Tensor, *, static: torch.Tensor, batch: torch.Tensor, num_windows: int) -> torch.Tensor:
    """Mean L1 norm of the flow of pseudo-static points (paper L_static), averaged over horizons and windows.

    Args:
        flows: (K, N, 2) point displacement [m]; static: (N,) bool; batch: (N,) window ids.
    """
    _check_flows(flows, len(static))
    norms = flows[:, static].abs().sum(dim=2)
    if norms.shape[1] == 0:
        return _zero(flows)
    return torch.stack([window_mean(n, batch[static], num_windows) for n in norms]).mean()


def _piece_groups(pieces: torch.Tensor, batch: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Points with a piece (id >= 0): their rows, a dense group id per (window, piece) and each group's window."""
    rows = torch.nonzero(pieces >= 0).flatten()
    key = batch[rows] * (int(pieces.max()) + 1) + pieces[rows]
    unique, group = torch.unique(key, return_inverse=True)
    return rows, group, torch.div(unique, int(pieces.max()) + 1, rounding_mode="floor")


def rigidity_loss(flows: torch.Tensor, *, pieces: torch.Tensor, batch: torch.Tensor, num_windows: int
                  ) -> torch.Tensor:
    """Piecewise rigidity (paper L_pr): per piece, mean L1 deviation of its points' flow from the piece's mean flow;
    averaged over the pieces of a window, then windows, then horizons.

    Args:
        flows: (K, N, 2) point displacement [m]; pieces: (N,) int64 piece id within its window, -1 = no piece;
        batch: (N,) window ids.
    """
    _check_flows(flows, len(pieces))
    if not bool((pieces >= 0).any()):
        return _zero(flows)
    rows, group, group_window = _piece_groups(pieces, batch)
    num_groups = len(group_window)
    counts = torch.bincount(group, minlength=num_groups).to(flows.dtype)
    losses = []
    for flow in flows[:, rows]:
        mean = flow.new_zeros(num_groups, 2).index_add(0, group, flow) / counts[:, None]
        deviation = (flow - mean[group]).abs().sum(dim=1)
        per_piece = flow.new_zeros(num_groups).index_add(0, group, deviation) / counts
        losses.append(window_mean(per_piece, group_window, num_windows))
    return torch.stack(losses).mean()


def temporal_consistency_loss(flows: torch.Tensor, *, frames: Sequence[int], batch: torch.Tensor,
                              num_windows: int) -> torch.Tensor:
    """Temporal consistency (paper L_tc): each point's flows rescaled to one frame step (f_t / t: f(+1), f(+2)/2,
    -f(-1)); mean over horizons of the L1 deviation from their mean; averaged over points and windows.

    Args:
        flows: (K, N, 2) point displacement [m] at frame offsets ``frames`` (K non-zero ints); batch: (N,).
    """
    _check_flows(flows, len(batch))
    if len(frames) != flows.shape[0] or 0 in frames:
        raise ValueError(f"frames must be {flows.shape[0]} non-zero frame offsets, got {tuple(frames)}")
    if len(frames) < 2:
        return _zero(flows)
    scale = torch.tensor([1.0 / t for t in frames], dtype=flows.dtype, device=flows.device)
    per_step = flows * scale[:, None, None]
    deviation = (per_step - per_step.mean(dim=0, keepdim=True)).abs().sum(dim=2).mean(dim=0)
    return window_mean(deviation, batch, num_windows)


def smoothness_loss(points: torch.Tensor, flows: torch.Tensor, *, batch: torch.Tensor, num_windows: int,
                    k: int = 8) -> torch.Tensor:
    """Neighbourhood smoothness (supplement, ablation): mean over each point's k nearest frame-0 neighbours of the
    squared L2 flow difference; averaged over points, windows and horizons.

    Args:
        points: (N, 3) frame-0 points [m]; flows: (K, N, 2); batch: (N,) window ids.
    """
    _check_flows(flows, len(points))
    neighbours = knn_indices(points, points, k=k + 1, query_batch=batch, reference_batch=batch,
                             num_windows=num_windows)[:, 1:]
    valid = neighbours >= 0
    if not bool(valid.any()):
        return _zero(flows)
    safe = neighbours.clamp(min=0)
    sq = ((flows[:, :, None, :] - flows[:, safe, :]) ** 2).sum(dim=3) * valid
    per_point = sq.sum(dim=2) / valid.sum(dim=1).clamp(min=1)
    has = valid.any(dim=1)
    return torch.stack([window_mean(p[has], batch[has], num_windows) for p in per_point]).mean()


def registration_loss(flows: torch.Tensor, *, registered: torch.Tensor, frames: Sequence[int], batch: torch.Tensor,
                      num_windows: int, norm: str = "squared", cells: torch.Tensor | None = None) -> torch.Tensor:
    """Cluster registration term: mean distance between each registered point's flow at frame t and t times its
    cluster's one-step displacement (constant velocity); averaged over points (or cells), windows and horizons.

    Args:
        flows: (K, N, 2) point displacement [m] at frame offsets ``frames``; registered: (N, 2) one-step
            displacement [m], NaN for points without one; batch: (N,) window ids.
        norm: ``squared`` (squared Euclidean [m^2], like Eq. 1: the pull grows with the error, so fast objects
            that the network still predicts at zero pull hardest) or ``l1`` [m].
        cells: (N,) linear BEV cell of each point: each cell's points are averaged first, so that every cell with
            a registered point counts once in its window (None: every point counts once).
    """
    _check_flows(flows, len(batch))
    if registered.shape != (len(batch), 2):
        raise ValueError(f"registered must be ({len(batch)}, 2), got {tuple(registered.shape)}")
    if len(frames) != flows.shape[0]:
        raise ValueError(f"frames must be {flows.shape[0]} frame offsets, got {tuple(frames)}")
    if norm not in REGISTRATION_NORMS:
        raise ValueError(f"norm must be one of {REGISTRATION_NORMS}, got {norm!r}")
    if cells is not None and cells.shape != batch.shape:
        raise ValueError(f"cells must be ({len(batch)},), got {tuple(cells.shape)}")
    rows = torch.isfinite(registered).all(dim=1)
    if not bool(rows.any()):
        return _zero(flows)
    step = registered[rows].to(flows.dtype)
    errors = [flow[rows] - t * step for flow, t in zip(flows, frames)]
    per_point = [(e ** 2).sum(dim=1) if norm == "squared" else e.abs().sum(dim=1) for e in errors]
    owner = batch[rows]
    if cells is not None:  # a (window, cell) group per cell, as the rigid pieces are grouped
        _, group, owner = _piece_groups(cells[rows], owner)
        counts = torch.bincount(group, minlength=len(owner)).to(flows.dtype)
        per_point = [d.new_zeros(len(owner)).index_add(0, group, d) / counts for d in per_point]
    return torch.stack([window_mean(d, owner, num_windows) for d in per_point]).mean()



def still_points(registered: torch.Tensor, *, frame_interval_s: float, still_mps: float) -> torch.Tensor:
    """(N,) bool: points whose cluster registered slower than ``still_mps`` [m/s] (rows without one: False).

    Optical flow noise calls some static points dynamic; their clusters register at zero shift. On 40 windows of
    the synthetic training set this finds 41% of the pseudo-dynamic points that are really static and none of the
    moving ones (pseudo-dynamic precision 0.57 -> 0.69).

    Args: registered: (N, 2) one-step displacement [m] (``model.registration``), NaN = none."""
    if registered.ndim != 2 or registered.shape[1] != 2:
        raise ValueError(f"registered must be (N, 2), got {tuple(registered.shape)}")
    return torch.nan_to_num(registered.norm(dim=1), nan=float("inf")) < still_mps * frame_interval_s


def pseudo_cell_states(*, dynamic: torch.Tensor, batch: torch.Tensor, cells: torch.Tensor, num_windows: int,
                       num_cells: int, dynamic_fraction: float = 0.4, known: torch.Tensor | None = None
                       ) -> torch.Tensor:
    """Pseudo motion state of every cell from its labelled frame-0 points.

    Args:
        dynamic: (N,) bool pseudo-dynamic; batch: (N,) window ids; cells: (N,) linear cell ids in [0, num_cells).
        dynamic_fraction: a cell moves when at least this share of its points is pseudo-dynamic.
        known: (N,) bool points that take part (default all); a cell with none gets no label.

    Returns:
        (num_windows, num_cells) int8: 1 moving, 0 still, -1 no labelled point (no label).
    """
    if not dynamic.shape == batch.shape == cells.shape or dynamic.ndim != 1:
        raise ValueError(f"dynamic, batch and cells must all be (N,), got {tuple(dynamic.shape)}, "
                         f"{tuple(batch.shape)} and {tuple(cells.shape)}")
    if not 0.0 < dynamic_fraction <= 1.0:
        raise ValueError(f"dynamic_fraction must be in (0, 1], got {dynamic_fraction}")
    if known is not None:
        if known.shape != dynamic.shape:
            raise ValueError(f"known must be {tuple(dynamic.shape)}, got {tuple(known.shape)}")
        dynamic, batch, cells = dynamic[known], batch[known], cells[known]
    slot = batch * num_cells + cells
    size = num_windows * num_cells
    counts = torch.bincount(slot, minlength=size)
    moving = torch.bincount(slot, weights=dynamic.to(torch.float64), minlength=size)
    states = torch.full((size,), -1, dtype=torch.int8, device=dynamic.device)
    labelled = counts > 0
    states[labelled] = (moving[labelled] >= dynamic_fraction * counts[labelled]).to(torch.int8)
    return states.reshape(num_windows, num_cells)


def state_loss(logit: torch.Tensor, states: torch.Tensor) -> torch.Tensor:
    """Balanced binary cross-entropy of the motion-state head: the mean over moving cells and the mean over still
    cells, averaged (moving cells are a few percent of a scene; unweighted, the head would learn "all still").

    Args:
        logit: (B, H, W) logit that a cell moves; states: (B, H, W) int 1 moving, 0 still, -1 no label.
    """
    if logit.shape != states.shape or logit.ndim != 3:
        raise ValueError(f"logit and states must both be (B, H, W), got {tuple(logit.shape)} and "
                         f"{tuple(states.shape)}")
    per_class = []
    for state in (0, 1):
        rows = states == state
        if bool(rows.any()):
            target = torch.full_like(logit[rows], float(state))
            per_class.append(F.binary_cross_entropy_with_logits(logit[rows], target))
    if not per_class:
        return _zero(logit)
    return torch.stack(per_class).mean()


def ground_truth_cell_states(target: torch.Tensor, valid: torch.Tensor, *, still_m: float = 0.01) -> torch.Tensor:
    """(B, H, W) int8 motion state of ground-truth cells (supervised runs): 1 where the cell moves more than
    ``still_m`` [m] at some horizon, 0 still (MotionNet's static rule), -1 invalid.

    Args: target: (B, K, 2, H, W) displacement [m]; valid: (B, H, W) bool."""
    if target.ndim != 5 or target.shape[2] != 2 or valid.shape != (target.shape[0], *target.shape[3:]):
        raise ValueError(f"target must be (B, K, 2, H, W) and valid (B, H, W), got {tuple(target.shape)} and "
                         f"{tuple(valid.shape)}")
    moving = (target.norm(dim=2) > still_m).any(dim=1)
    return torch.where(valid, moving.to(torch.int8), torch.full_like(moving, -1, dtype=torch.int8))


@dataclass
class TargetFrame:
    """Points of one target frame of a batch: points (M, 3) [m] in the windows' current ego frames, batch (M,),
    dynamic (M,) bool pseudo-dynamic mask."""

    points: torch.Tensor
    batch: torch.Tensor
    dynamic: torch.Tensor


@dataclass
class LossBatch:
    """What the self-supervised losses need of a batch of windows, as plain tensors.

    Attributes:
        num_windows: B. points: (N, 3) frame-0 (current sweep) points inside the grid [m]; batch: (N,) window ids;
        cells: (N,) linear BEV cell of each point; dynamic: (N,) bool pseudo-dynamic; pieces: (N,) int64 rigid piece
        id within its window, -1 = none; targets: frame offset t -> ``TargetFrame``; registered: (N, 2) one-step
        displacement [m] of each point's registered cluster (``model.registration``), NaN = none, or None when the
        batch was collated without registration.
    """

    num_windows: int
    points: torch.Tensor
    batch: torch.Tensor
    cells: torch.Tensor
    dynamic: torch.Tensor
    pieces: torch.Tensor
    targets: dict[int, TargetFrame]
    registered: torch.Tensor | None = None

    def to(self, device: str | torch.device) -> LossBatch:
        targets = {t: TargetFrame(f.points.to(device), f.batch.to(device), f.dynamic.to(device))
                   for t, f in self.targets.items()}
        registered = None if self.registered is None else self.registered.to(device)
        return LossBatch(self.num_windows, self.points.to(device), self.batch.to(device), self.cells.to(device),
                         self.dynamic.to(device), self.pieces.to(device), targets, registered)


def horizon_indices(frames: Sequence[int], *, frame_interval_s: float, horizons_s: Sequence[float]) -> list[int]:
    """Index into the model's horizons of every loss frame (frame t <-> horizon t * frame_interval_s)."""
    out = []
    for t in frames:
        index = horizon_index(horizons_s, t * frame_interval_s)
        if index is None:
            raise ValueError(f"loss frame {t} ({t * frame_interval_s:+.2f} s) is not a model horizon "
                             f"{tuple(horizons_s)}")
        out.append(index)
    return out


class SelfSupervisedLoss(nn.Module):
    """The paper's total loss lambda_mc L_mc + lambda_pr L_pr + lambda_tc L_tc (+ optional smoothness).

    Args:
        config: the ``loss:`` section. horizons_s: the model's output horizons [s], in its output order.
    """

    def __init__(self, config: LossConfig, *, horizons_s: Sequence[float]) -> None:
        super().__init__()
        self.config = config
        self.horizon_index = horizon_indices(config.frames, frame_interval_s=config.frame_interval_s,
                                             horizons_s=horizons_s)

    @property
    def term_weights(self) -> dict[str, float]:
        """The terms this config computes (those of weight > 0), each with its weight in the total."""
        cfg = self.config
        weights = {"chamfer": cfg.chamfer_weight,
                   # the static term is the masked Chamfer's other half
                   "static": cfg.chamfer_weight * cfg.static_weight if cfg.masked_chamfer else 0.0,
                   "rigidity": cfg.rigidity_weight, "temporal": cfg.temporal_weight,
                   "registration": cfg.registration_weight, "smooth": cfg.smooth_weight, "state": cfg.state_weight}
        return {name: w for name, w in weights.items() if w > 0}

    def forward(self, flow: torch.Tensor, batch: LossBatch, *, state_logit: torch.Tensor | None = None
                ) -> dict[str, torch.Tensor]:
        """flow: (B, K, 2, H, W) model output (ungated), state_logit: (B, H, W) of the motion-state head (when
        ``state_weight`` > 0) -> the enabled terms (unweighted) and the weighted ``total``."""
        cfg = self.config
        if flow.shape[0] != batch.num_windows:
            raise ValueError(f"flow has {flow.shape[0]} windows, the loss batch {batch.num_windows}")
        point_flow = gather_point_flow(flow, batch=batch.batch, cells=batch.cells)[self.horizon_index]
        nw = batch.num_windows
        # Frame-0 points that move: pseudo-dynamic, unless their cluster registered still (the static term and the
        # state head take those as static; the Chamfer keeps the mask as labelled, its targets have no registration).
        moving, known = batch.dynamic, None
        if batch.registered is not None:
            moving = moving & ~still_points(batch.registered, frame_interval_s=cfg.frame_interval_s,
                                            still_mps=cfg.registration.still_mps)
            if cfg.state_registered_only:  # moving for the state head only where a registration says so
                known = ~moving | torch.isfinite(batch.registered).all(dim=1)
        terms: dict[str, torch.Tensor] = {}
        weights = self.term_weights
        if "chamfer" in weights:
            terms["chamfer"] = torch.stack([self._chamfer(point_flow[i], batch, t)
                                            for i, t in enumerate(cfg.frames)]).mean()
        if "static" in weights:
            terms["static"] = static_loss(point_flow, static=~moving, batch=batch.batch, num_windows=nw)
        if "rigidity" in weights:
            terms["rigidity"] = rigidity_loss(point_flow, pieces=batch.pieces, batch=batch.batch, num_windows=nw)
        if "temporal" in weights:
            terms["temporal"] = temporal_consistency_loss(point_flow, frames=cfg.frames, batch=batch.batch,
                                                          num_windows=nw)
        if "registration" in weights:
            if batch.registered is None:
                raise ValueError("loss.registration_weight > 0 needs a loss batch collated with registration")
            terms["registration"] = registration_loss(point_flow, registered=batch.registered, frames=cfg.frames,
                                                      batch=batch.batch, num_windows=nw, norm=cfg.registration_norm,
                                                      cells=batch.cells if cfg.registration_average == "cells" else None)
        if "smooth" in weights:
            terms["smooth"] = smoothness_loss(batch.points, point_flow, batch=batch.batch, num_windows=nw,
                                              k=cfg.smooth_neighbours)
        if "state" in weights:
            if state_logit is None:
                raise ValueError("loss.state_weight > 0 needs the motion-state head's logit (model.motion_state)")
            h, w = state_logit.shape[1:]
            states = pseudo_cell_states(dynamic=moving, batch=batch.batch, cells=batch.cells, known=known,
                                        num_windows=nw, num_cells=h * w, dynamic_fraction=cfg.state_dynamic_fraction)
            terms["state"] = state_loss(state_logit.float(), states.reshape(nw, h, w))
        terms["total"] = sum((weights[name] * value for name, value in terms.items()), _zero(flow))
        return terms

    def _chamfer(self, flow: torch.Tensor, batch: LossBatch, frame: int) -> torch.Tensor:
        """Chamfer of frame 0 moved by ``flow`` (N, 2) against frame ``frame`` (dynamic points only when masked)."""
        target = batch.targets[frame]
        src_rows = batch.dynamic if self.config.masked_chamfer else torch.ones_like(batch.dynamic)
        tgt_rows = target.dynamic if self.config.masked_chamfer else torch.ones_like(target.dynamic)
        moved = batch.points[src_rows] + F.pad(flow[src_rows], (0, 1))
        return chamfer_distance(moved, target.points[tgt_rows], source_batch=batch.batch[src_rows],
                                target_batch=target.batch[tgt_rows], num_windows=batch.num_windows,
                                form=self.config.chamfer_form, reduction=self.config.chamfer_reduction,
                                max_distance=self.config.chamfer_max_distance)


def supervised_motion_loss(pred: torch.Tensor, target: torch.Tensor, *, valid: torch.Tensor,
                           weight: torch.Tensor | None = None, kind: str = "smooth_l1") -> torch.Tensor:
    """Supervised loss from ground-truth cell motion (upper-bound baseline), MotionNet style.

    Args:
        pred, target: (B, K, 2, H, W) displacement [m]; valid: (B, H, W) bool cells with valid ground truth.
        weight: optional (B, H, W) per-cell weight (e.g. MotionNet's per-category weights); default 1.
        kind: ``smooth_l1`` (MotionNet, beta 1 m) or ``l1``.

    Returns:
        scalar: weighted mean over valid cells of the per-element loss, averaged over K and (x, y).
    """
    if pred.shape != target.shape or pred.ndim != 5 or pred.shape[2] != 2:
        raise ValueError(f"pred and target must both be (B, K, 2, H, W), got {tuple(pred.shape)} and "
                         f"{tuple(target.shape)}")
    cells = (pred.shape[0], *pred.shape[3:])
    if valid.shape != cells:
        raise ValueError(f"valid must be {cells}, got {tuple(valid.shape)}")
    if weight is not None and weight.shape != cells:
        raise ValueError(f"weight must be {cells}, got {tuple(weight.shape)}")
    if kind not in ("smooth_l1", "l1"):
        raise ValueError(f"kind must be 'smooth_l1' or 'l1', got {kind!r}")
    # Invalid cells may hold NaN ground truth; zero them so masking cannot turn into NaN * 0.
    target = torch.where(torch.isfinite(target), target, torch.zeros_like(target))
    per_element = (F.smooth_l1_loss(pred, target, reduction="none", beta=1.0) if kind == "smooth_l1"
                   else (pred - target).abs())
    per_cell = per_element.mean(dim=(1, 2))
    cell_weight = valid.to(pred.dtype) if weight is None else valid.to(pred.dtype) * weight
    denom = cell_weight.sum()
    if float(denom) == 0:
        return _zero(pred)
    return (per_cell * cell_weight).sum() / denom


class SupervisedMotionLoss(nn.Module):
    """Module form of ``supervised_motion_loss`` (``kind`` fixed at construction)."""

    def __init__(self, *, kind: str = "smooth_l1") -> None:
        super().__init__()
        if kind not in ("smooth_l1", "l1"):
            raise ValueError(f"kind must be 'smooth_l1' or 'l1', got {kind!r}")
        self.kind = kind

    def forward(self, pred: torch.Tensor, target: torch.Tensor, *, valid: torch.Tensor,
                weight: torch.Tensor | None = None) -> torch.Tensor:
        return supervised_motion_loss(pred, target, valid=valid, weight=weight, kind=self.kind)
