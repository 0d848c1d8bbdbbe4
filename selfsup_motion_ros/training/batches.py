"""Training samples -> tensors: labelled windows for the self-supervised losses, ground-truth samples for the
supervised baseline. Both give the model the same input (its sweeps in the current ego frame, oldest first)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from selfsup_motion_ros.core.config import Config
from selfsup_motion_ros.labels.mask import DYNAMIC, IGNORE
from selfsup_motion_ros.labels.window import LabelledWindow
from selfsup_motion_ros.model.inputs import pack_sweeps
from selfsup_motion_ros.model.losses import LossBatch, WindowArrays, collate_windows


@dataclass
class GtSample:
    """One sweep of a bag with ground truth: the model's input frames and the cell motion at its horizons.

    Attributes:
        stamp_ns: the sweep's stamp. frames: input sweeps (N_t, 4) in the current ego frame, oldest first.
        displacement: (K, H, W, 2) float32 ground-truth cell displacement [m] at ``horizons_s``.
        valid: (H, W) bool cells with valid ground truth at every horizon. non_empty: (H, W) bool occupied cells.
        foreground: (H, W) bool cells whose majority is an object (not background).
        horizons_s: (K,) horizons [s].
    """

    stamp_ns: int
    frames: list[np.ndarray]
    displacement: np.ndarray
    valid: np.ndarray
    non_empty: np.ndarray
    foreground: np.ndarray
    horizons_s: tuple[float, ...]


@dataclass
class ModelInput:
    """The flat model input of a batch (see ``model.inputs``)."""

    points: torch.Tensor
    frame_index: torch.Tensor
    batch_size: int


def model_input(frames_per_sample: Sequence[Sequence[np.ndarray]], *, device: str) -> ModelInput:
    points, frame_index = pack_sweeps(frames_per_sample, device=device)
    return ModelInput(points, frame_index, len(frames_per_sample))


def window_arrays(window: LabelledWindow, *, frame_interval_s: float) -> WindowArrays:
    """The loss view of a window: frames keyed by their step (offset / interval), points labelled "ignore" dropped
    (they take part in no loss), pieces of the kept frame-0 points."""
    points, dynamic = {}, {}
    pieces = None
    for k, offset in enumerate(window.frame_offsets):
        step = int(round(float(offset) / frame_interval_s))
        keep = window.frame_masks[k] != IGNORE
        points[step] = window.frame_points[k][keep]
        dynamic[step] = window.frame_masks[k][keep] == DYNAMIC
        if k == 0:
            pieces = window.pieces[keep]
    return WindowArrays(points=points, dynamic=dynamic, pieces=pieces)


def self_supervised_batch(windows: Sequence[LabelledWindow], config: Config, *, device: str
                          ) -> tuple[ModelInput, LossBatch]:
    """Model input and loss batch of labelled windows (their input offsets must match the model's frames)."""
    n = config.model.num_frames
    for w in windows:
        if len(w.input_points) != n:
            raise ValueError(f"window {w.stamp_ns} has {len(w.input_points)} input sweeps, the model takes {n}")
    inputs = model_input([w.input_points for w in windows], device=device)
    arrays = [window_arrays(w, frame_interval_s=config.loss.frame_interval_s) for w in windows]
    loss_batch = collate_windows(arrays, frames=config.loss.frames, grid=config.grid, ego_box=config.model.ego_box,
                                 device=device)
    return inputs, loss_batch


def supervised_batch(samples: Sequence[GtSample], horizons_s: Sequence[float], *, device: str,
                     background_weight: float = 1.0) -> tuple[ModelInput, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Model input, (B, K, 2, H, W) target displacement in the model's horizon order, (B, H, W) valid cells and
    (B, H, W) cell weights (1 on object cells, ``background_weight`` elsewhere)."""
    targets = []
    for s in samples:
        index = [_index_of(s.horizons_s, h) for h in horizons_s]
        targets.append(np.moveaxis(s.displacement[index], -1, 1))  # (K, 2, H, W)
    target = torch.from_numpy(np.stack(targets)).to(device)
    valid = torch.from_numpy(np.stack([s.valid & s.non_empty for s in samples])).to(device)
    foreground = torch.from_numpy(np.stack([s.foreground for s in samples])).to(device)
    weight = torch.where(foreground, 1.0, background_weight).to(target.dtype)
    return model_input([s.frames for s in samples], device=device), target, valid, weight


def _index_of(horizons_s: Sequence[float], horizon: float) -> int:
    for i, h in enumerate(horizons_s):
        if abs(h - horizon) < 1e-6:
            return i
    raise ValueError(f"ground truth has horizons {tuple(horizons_s)}, the model predicts {horizon} s")
