"""PointPillars-style pillar feature net: per sweep, a BEV feature map of learned per-pillar features.

Each point gets 9 features (x, y, z, intensity, offsets to its pillar's point mean (3) and to the pillar centre
(x, y)), a shared Linear + BatchNorm + ReLU, then a max over the pillar's points. All pillar work is scatter ops on
the flat ``(N, 4)`` batch (see ``model.inputs``); a pillar is one BEV cell of one sweep of one window.
"""

from __future__ import annotations

import torch
from torch import nn

from selfsup_motion_ros.core.bev import GridConfig
from selfsup_motion_ros.model.inputs import Crop, check_points, keep_mask, linear_cells

POINT_FEATURES = 9


def _order_key(points: torch.Tensor) -> torch.Tensor:
    """(N,) pseudo-random key in [0, 1) computed from each point's coordinates.

    Ranking points within a pillar by this key picks which ``max_points`` are kept independently of the input order
    (the original samples at random, which no test can pin down).
    """
    h = torch.sin(points[:, 0] * 12.9898 + points[:, 1] * 78.233 + points[:, 2] * 37.719 + points[:, 3] * 4.581)
    return torch.frac(h.double() * 43758.5453).abs()


def rank_in_pillar(pillar: torch.Tensor, order_key: torch.Tensor) -> torch.Tensor:
    """(N,) int64 rank of each point among the points of its pillar, ordered by ``order_key``.

    Args:
        pillar: (N,) int64 pillar id >= 0 of each point.
        order_key: (N,) float key in [0, 1); lower keys rank first.
    """
    if len(pillar) == 0:
        return torch.zeros_like(pillar)
    if float(order_key.min()) < 0 or float(order_key.max()) >= 1:
        raise ValueError(f"order keys must lie in [0, 1), got [{float(order_key.min())}, {float(order_key.max())}]")
    # One sort of an int64 (pillar, key) composite: the key quantised to the bits the pillar ids leave free
    # (>= 30 for 2**32 pillars), 2.5x faster than a stable key sort followed by a stable pillar sort.
    key_bits = 62 - int(pillar.max()).bit_length()
    composite = (pillar << key_bits) | (order_key * float(1 << key_bits)).long()
    by_pillar = torch.sort(composite, stable=True).indices
    sorted_pillar = pillar.index_select(0, by_pillar)
    _, counts = torch.unique_consecutive(sorted_pillar, return_counts=True)
    starts = torch.cumsum(counts, 0) - counts
    rank_sorted = torch.arange(len(pillar), device=pillar.device) - torch.repeat_interleave(starts, counts)
    rank = torch.empty_like(rank_sorted)
    rank[by_pillar] = rank_sorted
    return rank


def pillar_point_features(points: torch.Tensor, pillar: torch.Tensor, cell: torch.Tensor, *, num_pillars: int,
                          grid: GridConfig) -> torch.Tensor:
    """(N, 9) per-point pillar features: x, y, z, intensity, offset to the pillar mean (3), offset to its centre (2).

    Args:
        points: (N, 4) x, y, z [m], intensity, all inside the crop.
        pillar: (N,) int64 pillar id in [0, num_pillars); cell: (N,) int64 linear BEV cell of each point.
    """
    xyz = points[:, :3]
    features = points.new_empty(len(points), POINT_FEATURES)
    features[:, :4] = points[:, :4]
    sums = xyz.new_zeros(num_pillars, 4)
    sums[:, :3].index_add_(0, pillar, xyz)
    sums[:, 3].index_add_(0, pillar, torch.ones_like(xyz[:, 0]))
    per_point = sums.index_select(0, pillar)       # one gather: the pillar's sums and count for each point
    torch.sub(xyz, per_point[:, :3] / per_point[:, 3:], out=features[:, 4:7])
    centre_x = grid.x_range[0] + ((cell % grid.width).to(xyz.dtype) + 0.5) * grid.cell_size
    row = torch.div(cell, grid.width, rounding_mode="floor")
    centre_y = grid.y_range[0] + (row.to(xyz.dtype) + 0.5) * grid.cell_size
    torch.sub(xyz[:, 0], centre_x, out=features[:, 7])
    torch.sub(xyz[:, 1], centre_y, out=features[:, 8])
    return features


class _PointLinear(torch.autograd.Function):
    """``point_linear``: torch's Linear on the same tensors, with the weight's gradient taken as features^T @ grad
    (a (F, M) x (M, C) product) instead of grad^T @ features, and the forward outside autograd's matmul path; on
    240k x 9 point features that is 7 ms forward and backward against 30 ms (2 AVX2 cores, MKL)."""

    @staticmethod
    def forward(ctx, features: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
        ctx.save_for_backward(features, weight)
        return nn.functional.linear(features, weight, bias)

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        features, weight = ctx.saved_tensors
        # Under autocast the output (and so its gradient) is in the autocast dtype; so are the products here.
        needs_features, needs_weight, needs_bias = ctx.needs_input_grad
        grad_features = (grad @ weight.to(grad.dtype)).to(features.dtype) if needs_features else None
        grad_weight = (features.t().to(grad.dtype) @ grad).t().to(weight.dtype) if needs_weight else None
        grad_bias = grad.sum(0).to(weight.dtype) if needs_bias else None
        return grad_features, grad_weight, grad_bias


def point_linear(features: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None = None) -> torch.Tensor:
    """(M, C) linear map of (M, F) point features by a (C, F) weight and (C,) bias, as ``nn.functional.linear``,
    with a faster gradient for many points and few features (``_PointLinear``).

    Args:
        features: (M, F) float. weight: (C, F) float. bias: (C,) float or None.
    """
    if features.ndim != 2 or weight.ndim != 2 or features.shape[1] != weight.shape[1] or \
            (bias is not None and bias.shape != weight.shape[:1]):
        raise ValueError(f"point_linear takes (M, F) features, a (C, F) weight and a (C,) bias, got "
                         f"{tuple(features.shape)}, {tuple(weight.shape)} and "
                         f"{None if bias is None else tuple(bias.shape)}")
    if torch.is_grad_enabled() and any(t is not None and t.requires_grad for t in (features, weight, bias)):
        return _PointLinear.apply(features, weight, bias)
    return nn.functional.linear(features, weight, bias)


def _scatter_amax(features: torch.Tensor, pillar: torch.Tensor, *, num_pillars: int) -> torch.Tensor:
    """(num_pillars, C) ``max(0, max_i f_i)`` per pillar by torch's scatter amax over a zero canvas (with torch's
    backward where it records one)."""
    # One zero row expanded (scatter_reduce writes into a copy): an ONNX export then holds no canvas constant.
    canvas = features.new_zeros(1, features.shape[1]).expand(num_pillars, -1)
    return canvas.scatter_reduce(0, pillar[:, None].expand_as(features), features, reduce="amax")


class _PillarMax(torch.autograd.Function):
    """``pillar_max`` with a cheaper backward than torch's amax one (about half its whole-array passes): each
    output's gradient goes to the points that equal it, and the even split between ties (duplicate points, a
    feature of exactly 0 against the zero canvas) runs only when some output has more than one."""

    @staticmethod
    def forward(ctx, features: torch.Tensor, pillar: torch.Tensor, num_pillars: int) -> torch.Tensor:
        canvas = _scatter_amax(features, pillar, num_pillars=num_pillars)
        ctx.save_for_backward(features, pillar, canvas)
        return canvas

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> tuple[torch.Tensor, None, None]:
        features, pillar, canvas = ctx.saved_tensors
        winner = features == canvas.index_select(0, pillar)
        grad_features = grad.index_select(0, pillar).mul_(winner)
        # Every positive output has at least one winner, so equal counts mean exactly one each and no point tied
        # with the zero canvas. count_nonzero: a bool sum() is 25x slower on these sizes.
        if int(torch.count_nonzero(winner)) != int(torch.count_nonzero(canvas > 0)):
            ties = (canvas == 0).to(grad.dtype).index_add_(0, pillar, winner.to(grad.dtype))
            grad_features.div_(ties.index_select(0, pillar))
        return grad_features, None, None


def pillar_max(features: torch.Tensor, pillar: torch.Tensor, *, num_pillars: int) -> torch.Tensor:
    """(num_pillars, C) max of zero and each pillar's point features: ``max(0, max_i f_i)``, i.e. the max of the
    ReLU'd features, 0 in empty pillars. The gradient is torch's ``scatter_reduce(amax, include_self=True)`` one
    (ties share it evenly), computed in about half the time when ``features`` require it.

    Args:
        features: (M, C) float point features. pillar: (M,) int64 pillar id in [0, num_pillars) of each point.
    """
    if features.ndim != 2 or pillar.shape != features.shape[:1]:
        raise ValueError(f"pillar_max takes (M, C) features and (M,) pillars, got {tuple(features.shape)} and "
                         f"{tuple(pillar.shape)}")
    if features.requires_grad and torch.is_grad_enabled():
        return _PillarMax.apply(features, pillar, num_pillars)
    return _scatter_amax(features, pillar, num_pillars=num_pillars)


class PillarFeatureNet(nn.Module):
    """Pillar encoder: flat points of B windows x T sweeps -> (B, T, C, H, W) BEV features.

    Args (keyword-only):
        grid: crop and cells. num_frames: T. out_channels: C (paper 32).
        max_points_per_pillar: points kept per pillar (paper 20). ego_box: (x0, x1, y0, y1) [m] removed, or None.
    """

    def __init__(self, *, grid: GridConfig, num_frames: int, out_channels: int = 32, max_points_per_pillar: int = 20,
                 ego_box: tuple[float, float, float, float] | None = None) -> None:
        super().__init__()
        if max_points_per_pillar < 1:
            raise ValueError(f"max_points_per_pillar must be >= 1, got {max_points_per_pillar}")
        self.grid = grid
        self.num_frames = num_frames
        self.out_channels = out_channels
        self.max_points_per_pillar = max_points_per_pillar
        self.ego_box = ego_box
        self.linear = nn.Linear(POINT_FEATURES, out_channels, bias=False)
        self.norm = nn.BatchNorm1d(out_channels)

    def forward(self, points: torch.Tensor, frame_index: torch.Tensor, batch_size: int, *,
                crop: Crop | None = None) -> torch.Tensor:
        """points: (N, 4) x, y, z [m], intensity; frame_index: (N,) b * T + t -> (B, T, C, H, W) features, or
        (B, T, C, S, S) of each sample's ``crop`` window (per-point features keep their full-grid coordinates)."""
        features, pillar, (height, width) = self.pillar_inputs(points, frame_index, batch_size, crop=crop)
        return self.encode(features, pillar, batch_size=batch_size, height=height, width=width)

    def pillar_inputs(self, points: torch.Tensor, frame_index: torch.Tensor, batch_size: int, *,
                      crop: Crop | None = None) -> tuple[torch.Tensor, torch.Tensor, tuple[int, int]]:
        """The learned part's input: (M, 9) features of the kept points (``pillar_point_features``), their (M,)
        int64 pillar ``(b * T + t) * H * W + cell`` and the maps' (H, W); arguments as in ``forward``."""
        num_maps = batch_size * self.num_frames
        check_points(points, frame_index, num_frames_total=num_maps)
        # Every test on all N points first, then one compaction: the boolean selections, not the arithmetic,
        # dominate the encoder on real sweeps.
        keep = keep_mask(points, grid=self.grid, ego_box=self.ego_box)
        cell = linear_cells(points, grid=self.grid)
        frame_index = frame_index.long()
        height, width = self.grid.shape
        map_cell = cell
        if crop is not None:
            crop.check(self.grid, batch_size)
            inside, map_cell = crop.local_cells(cell, torch.div(frame_index, self.num_frames, rounding_mode="floor"),
                                                grid=self.grid)
            keep &= inside
            height = width = crop.size
        num_pillars = num_maps * height * width
        # Points left out go to an extra pillar num_pillars, which is never ranked nor kept.
        pillar = torch.where(keep, frame_index * (height * width) + map_cell, num_pillars)
        rows = torch.nonzero(keep & self._within_cap(points, pillar, num_pillars=num_pillars)).flatten()
        # index_select, not advanced indexing: 3-6x faster gathers on ~100k points (one thread)
        points, pillar, cell = (t.index_select(0, rows) for t in (points[:, :4], pillar, cell))
        features = pillar_point_features(points, pillar, cell, num_pillars=num_pillars, grid=self.grid)
        return features, pillar, (height, width)

    def encode(self, features: torch.Tensor, pillar: torch.Tensor, *, batch_size: int, height: int, width: int
               ) -> torch.Tensor:
        """(M, 9) point features and (M,) pillar ids (``pillar_inputs``) -> (B, T, C, H, W): shared Linear + BN +
        ReLU, then the max over each pillar's points (the part an ONNX export takes in)."""
        num_pillars = batch_size * self.num_frames * height * width
        if features.shape[0] == 0:
            return self._to_maps(features.new_zeros(1, self.out_channels).expand(num_pillars, -1), batch_size,
                                 height, width)
        # The ReLU after the norm is folded into the max: max(0, max_i f_i) = max_i relu(f_i), 0 in empty cells.
        # The Linear's bias is None but after BatchNorm folding (model.export), which gives it one.
        points = point_linear(features, self.linear.weight, self.linear.bias)
        canvas = pillar_max(self.norm(points), pillar, num_pillars=num_pillars)
        return self._to_maps(canvas, batch_size, height, width)

    def _within_cap(self, points: torch.Tensor, pillar: torch.Tensor, *, num_pillars: int) -> torch.Tensor:
        """(N,) bool: the first ``max_points_per_pillar`` points of each pillar by ``_order_key``; only crowded
        pillars get ranked, the extra pillar ``num_pillars`` (points left out) never."""
        within = torch.ones_like(pillar, dtype=torch.bool)
        counts = torch.bincount(pillar, minlength=num_pillars + 1)
        counts[num_pillars] = 0
        crowded = counts.index_select(0, pillar) > self.max_points_per_pillar
        if bool(crowded.any()):
            rows = torch.nonzero(crowded).flatten()
            rank = rank_in_pillar(pillar.index_select(0, rows), _order_key(points.index_select(0, rows)))
            within[rows[rank >= self.max_points_per_pillar]] = False
        return within

    def _to_maps(self, canvas: torch.Tensor, batch_size: int, height: int, width: int) -> torch.Tensor:
        """(B * T * H * W, C) canvas -> (B, T, C, H, W), a view (channels-last for a written canvas): a channels-last
        STPN takes it without a copy, a contiguous one makes its own."""
        canvas = canvas.view(batch_size, self.num_frames, height, width, self.out_channels)
        return canvas.permute(0, 1, 4, 2, 3)
