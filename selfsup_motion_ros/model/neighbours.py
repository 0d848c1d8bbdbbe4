"""Nearest neighbours for the losses: KD-tree indices without gradient, then a differentiable gather.

The index search (KD-trees, all cores) is piecewise constant in the point positions, so gathering the found
neighbours with torch indexing gives the same loss and gradient as a dense ``torch.cdist`` minimum, at a fraction of
its memory. Point sets of several windows are searched window by window (``batch`` ids), never across windows.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from pykdtree.kdtree import KDTree
from scipy.spatial import cKDTree


def _window_slices(batch: torch.Tensor, num_windows: int) -> list[np.ndarray]:
    """Per window, the (sorted) row indices of its points."""
    ids = batch.detach().cpu().numpy()
    order = np.argsort(ids, kind="stable")
    bounds = np.searchsorted(ids[order], np.arange(num_windows + 1))
    return [order[bounds[b]:bounds[b + 1]] for b in range(num_windows)]


def _search_ckdtree(reference: np.ndarray, query: np.ndarray, *, k: int, p: float, max_distance: float
                    ) -> np.ndarray:
    """(M, k) or (M,) row indices of the k nearest of ``reference`` (N, D) for each ``query`` row, by scipy's
    cKDTree (any Minkowski norm); an index >= N: none nearer than ``max_distance``."""
    return np.asarray(cKDTree(reference).query(query, k=k, p=p, workers=-1, distance_upper_bound=max_distance)[1])


def _search_pykdtree(reference: np.ndarray, query: np.ndarray, *, k: int, p: float, max_distance: float
                     ) -> np.ndarray:
    """``_search_ckdtree`` by pykdtree, Euclidean only: the same neighbours in half the time or less
    (``bench/bench_chamfer.py``)."""
    if p != 2.0:
        raise ValueError(f"pykdtree searches Euclidean distances only, got p={p}")
    bound = None if math.isinf(max_distance) else max_distance
    return KDTree(reference).query(query, k=k, distance_upper_bound=bound)[1].astype(np.int64)


def _search(reference: np.ndarray, query: np.ndarray, *, k: int, p: float, max_distance: float) -> np.ndarray:
    """The faster tree for the norm: pykdtree for Euclidean distances, cKDTree for the others."""
    search = _search_pykdtree if p == 2.0 else _search_ckdtree
    return search(reference, query, k=k, p=p, max_distance=max_distance)


def knn_indices(query: torch.Tensor, reference: torch.Tensor, *, k: int = 1, p: float = 2.0,
                query_batch: torch.Tensor | None = None, reference_batch: torch.Tensor | None = None,
                num_windows: int | None = None, max_distance: float = math.inf) -> torch.Tensor:
    """Indices of the k nearest ``reference`` points of every ``query`` point (no gradient).

    Args:
        query: (M, D) points; reference: (N, D) points (same D).
        k: neighbours per query point. p: Minkowski norm of the distance (2 Euclidean, 1 L1).
        query_batch, reference_batch: (M,), (N,) int64 window id of each point (both or neither); neighbours are
            searched in the query point's own window only. num_windows: windows in the batch (default max id + 1).
        max_distance: only references nearer than this count (the search prunes everything farther).

    Returns:
        (M, k) int64 row indices into ``reference``, nearest first; -1 where the window has fewer than k references
        nearer than ``max_distance``.
    """
    if query.ndim != 2 or reference.ndim != 2 or query.shape[1] != reference.shape[1]:
        raise ValueError(f"query and reference must be (M, D) and (N, D), got {tuple(query.shape)} and "
                         f"{tuple(reference.shape)}")
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    if (query_batch is None) != (reference_batch is None):
        raise ValueError("give both query_batch and reference_batch, or neither")
    if query_batch is None:
        query_batch = torch.zeros(len(query), dtype=torch.long)
        reference_batch = torch.zeros(len(reference), dtype=torch.long)
        num_windows = 1
    elif num_windows is None:
        num_windows = max(_max_id(query_batch), _max_id(reference_batch)) + 1
    q_np = query.detach().cpu().numpy().astype(np.float64, copy=False)
    r_np = reference.detach().cpu().numpy().astype(np.float64, copy=False)
    out = np.full((len(query), k), -1, dtype=np.int64)
    for q_rows, r_rows in zip(_window_slices(query_batch, num_windows), _window_slices(reference_batch, num_windows)):
        if len(q_rows) == 0 or len(r_rows) == 0:
            continue
        kk = min(k, len(r_rows))
        found = _search(r_np[r_rows], q_np[q_rows], k=kk, p=p, max_distance=max_distance).reshape(len(q_rows), kk)
        # Both trees mark "none within the bound" with an index >= the reference count; out keeps -1 there.
        out[q_rows, :kk] = np.where(found < len(r_rows), r_rows[np.minimum(found, len(r_rows) - 1)], -1)
    return torch.from_numpy(out).to(query.device)


def _max_id(batch: torch.Tensor) -> int:
    return int(batch.max()) if batch.numel() else -1


def nearest_neighbours(query: torch.Tensor, reference: torch.Tensor, *, p: float = 2.0,
                       query_batch: torch.Tensor | None = None, reference_batch: torch.Tensor | None = None,
                       num_windows: int | None = None, max_distance: float = math.inf
                       ) -> tuple[torch.Tensor, torch.Tensor]:
    """Differentiable nearest neighbour of every query point (``knn_indices``' arguments).

    Returns:
        neighbour: (M, D) the nearest reference point of each query point (gradient flows to ``reference``);
        found: (M,) bool, false where the query's window has no reference point nearer than ``max_distance`` (those
        rows of ``neighbour`` are copies of the query, detached).
    """
    index = knn_indices(query, reference, k=1, p=p, query_batch=query_batch, reference_batch=reference_batch,
                        num_windows=num_windows, max_distance=max_distance)[:, 0]
    found = index >= 0
    if bool(found.all()):
        return reference[index], found
    neighbour = query.detach().clone()
    neighbour[found] = reference[index[found]]
    return neighbour, found
