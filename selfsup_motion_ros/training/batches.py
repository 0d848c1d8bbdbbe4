"""Training samples -> tensors: labelled windows for the self-supervised losses, ground-truth samples for the
supervised baseline. Both give the model the same input (its sweeps in the current ego frame, oldest first)."""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Sequence
from concurrent.futures import Executor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from functools import partial

import numpy as np
import torch

from selfsup_motion_ros.config import Config
from selfsup_motion_ros.core.bev import GridConfig
from selfsup_motion_ros.core.checks import InputError
from selfsup_motion_ros.core.types import horizon_index
from selfsup_motion_ros.data.gt_samples import GtSample
from selfsup_motion_ros.labels.mask import DYNAMIC, IGNORE, STATIC
from selfsup_motion_ros.labels.window import LabelledWindow
from selfsup_motion_ros.model.config import RegistrationConfig
from selfsup_motion_ros.model.inputs import Crop, keep_mask, linear_cells, pack_sweeps
from selfsup_motion_ros.model.losses import LossBatch, TargetFrame
from selfsup_motion_ros.model.registration import register_clusters
from selfsup_motion_ros.training.augment import NUM_TRANSFORMS, augment_sample
from selfsup_motion_ros.training.samples import TrainingSample


@dataclass
class ModelInput:
    """The flat model input of a batch (see ``model.inputs``)."""

    points: torch.Tensor
    frame_index: torch.Tensor
    batch_size: int


def model_input(frames_per_sample: Sequence[Sequence[np.ndarray]], *, device: str) -> ModelInput:
    points, frame_index = pack_sweeps(frames_per_sample, device=device)
    return ModelInput(points, frame_index, len(frames_per_sample))


@dataclass(frozen=True)
class _LossView:
    """A window as the losses see it: frames keyed by their step t (offset / interval; 0 = current sweep), points
    (N_t, 3+) [m] and (N_t,) bool dynamic masks without the points labelled "ignore" (they take part in no loss),
    (N_0,) pieces of the kept frame-0 points."""

    points: dict[int, np.ndarray]
    dynamic: dict[int, np.ndarray]
    pieces: np.ndarray


def _frame_steps(window: LabelledWindow, frame_interval_s: float) -> list[int]:
    """The step t (offset / interval) of each of the window's loss frames, in their order."""
    return [int(round(float(offset) / frame_interval_s)) for offset in window.frame_offsets]


def _loss_view(window: LabelledWindow, *, frame_interval_s: float) -> _LossView:
    points, dynamic, pieces = {}, {}, None
    for k, step in enumerate(_frame_steps(window, frame_interval_s)):
        keep = window.frame_masks[k] != IGNORE
        points[step] = window.frame_points[k][keep]
        dynamic[step] = window.frame_masks[k][keep] == DYNAMIC
        if k == 0:
            pieces = window.pieces[keep]
    return _LossView(points, dynamic, pieces)


def _check_frames(b: int, view: _LossView, frames: Sequence[int]) -> None:
    missing = [t for t in (0, *frames) if t not in view.points]
    if missing:
        raise InputError(f"window {b} lacks loss frames {missing} (steps); it has {sorted(view.points)}")
    for t in (0, *frames):
        bad = ~np.isfinite(view.points[t][:, :3]).all(axis=1)
        if bad.any():
            raise InputError(f"window {b} frame {t}: points hold NaN/inf at rows {np.flatnonzero(bad)[:5].tolist()}")


def _registration_inputs(window: LabelledWindow, *, frames: Sequence[int], frame_interval_s: float,
                         config: RegistrationConfig) -> tuple[np.ndarray, np.ndarray, dict]:
    """``register_clusters``' points, dynamic mask and targets of a window (see ``register_window``)."""
    view = _loss_view(window, frame_interval_s=frame_interval_s)
    _check_frames(0, view, frames)
    # The search looks at a target frame's candidate points only, so "ignore" points may stay in as non-candidates.
    candidate = (lambda mask: mask != STATIC) if config.unlabelled_targets else (lambda mask: mask == DYNAMIC)
    targets = {t: (window.frame_points[k], candidate(window.frame_masks[k]))
               for k, t in enumerate(_frame_steps(window, frame_interval_s)) if t in frames}
    return view.points[0], view.dynamic[0], targets


def register_window(window: LabelledWindow, *, frames: Sequence[int], frame_interval_s: float,
                    config: RegistrationConfig) -> np.ndarray:
    """(N_kept, 2) ``register_clusters`` of a window's frame-0 dynamic points (those not labelled "ignore") over
    its loss ``frames`` (steps of ``frame_interval_s``); the targets are each frame's dynamic points, and with
    ``config.unlabelled_targets`` its "ignore" points too."""
    points, dynamic, targets = _registration_inputs(window, frames=frames, frame_interval_s=frame_interval_s,
                                                    config=config)
    return register_clusters(points, dynamic, targets, frame_interval_s=frame_interval_s, config=config)


def collate_windows(windows: Sequence[LabelledWindow], *, frames: Sequence[int], grid: GridConfig,
                    ego_box: tuple[float, float, float, float] | None = None,
                    registration: RegistrationConfig | None = None, frame_interval_s: float = 0.5,
                    registered: Sequence[np.ndarray | None] | None = None, crop: Crop | None = None,
                    crop_targets: bool = False, device: str | torch.device = "cpu") -> LossBatch:
    """Stack labelled windows into a ``LossBatch`` of their loss ``frames`` (steps of ``frame_interval_s``):
    points labelled "ignore", outside the grid's crop or on the ego box are dropped.

    With ``registration`` each window's dynamic clusters are registered over ``frames`` before the crop, so a
    cluster near the grid's edge still finds its points beyond it; ``registered`` gives that registration per
    window, (N_kept, 2) as ``register_window`` returns it (None entries are registered here).

    With ``crop`` (a cropped prediction) frame-0 points outside their window's crop leave too (they have no
    predicted flow) and cells are crop cells. Target frames keep every point for the one-directional Chamfer (a
    moved point near the crop's edge must still find its true neighbour beyond it); ``crop_targets`` keeps only
    targets inside the crop, for the symmetric form, whose target -> source direction would otherwise pull every
    target outside the crop towards the crop's edge."""
    if not windows:
        raise ValueError("collate_windows: got no windows")
    if registered is not None and len(registered) != len(windows):
        raise ValueError(f"collate_windows: {len(registered)} registrations for {len(windows)} windows")
    if crop is not None:
        crop.check(grid, len(windows))
    parts: dict[int, list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]] = {t: [] for t in (0, *frames)}
    cells, pieces, registrations = [], [], []
    for b, window in enumerate(windows):
        view = _loss_view(window, frame_interval_s=frame_interval_s)
        _check_frames(b, view, frames)
        if registration is not None:
            steps = registered[b] if registered is not None else None
            if steps is None:
                steps = register_window(window, frames=frames, frame_interval_s=frame_interval_s,
                                        config=registration)
            elif np.shape(steps) != (len(view.points[0]), 2):
                raise ValueError(f"window {b}: registered must be ({len(view.points[0])}, 2), got "
                                 f"{np.shape(steps)}")
            steps = np.asarray(steps, np.float32)
        for t in parts:
            pts = torch.as_tensor(view.points[t][:, :3], dtype=torch.float32)
            keep = keep_mask(pts, grid=grid, ego_box=ego_box)
            cropped = crop is not None and (t == 0 or crop_targets)
            frame_cells = linear_cells(pts, grid=grid) if t == 0 or cropped else None
            if cropped:
                inside, frame_cells = crop.local_cells(frame_cells, torch.full_like(frame_cells, b), grid=grid)
                keep &= inside
            # One index per window and frame: boolean indexing of each array would find the rows again each time.
            rows = torch.nonzero(keep).flatten()
            dyn = torch.as_tensor(view.dynamic[t]).index_select(0, rows)
            parts[t].append((pts.index_select(0, rows), torch.full((len(rows),), b, dtype=torch.long), dyn))
            if t == 0:
                cells.append(frame_cells.index_select(0, rows))
                pieces.append(torch.as_tensor(view.pieces, dtype=torch.long).index_select(0, rows))
                if registration is not None:
                    registrations.append(torch.from_numpy(steps).index_select(0, rows))
    stacked = {t: [torch.cat(column) for column in zip(*rows)] for t, rows in parts.items()}
    points0, batch0, dynamic0 = stacked[0]
    targets = {t: TargetFrame(*stacked[t]) for t in frames}
    return LossBatch(len(windows), points0, batch0, torch.cat(cells), dynamic0, torch.cat(pieces), targets,
                     torch.cat(registrations) if registrations else None).to(device)


def self_supervised_batch(windows: Sequence[LabelledWindow], config: Config, *, device: str
                          ) -> tuple[ModelInput, LossBatch]:
    """Model input and loss batch of labelled windows (their input offsets must match the model's frames)."""
    n = config.model.num_frames
    for w in windows:
        if len(w.input_points) != n:
            raise ValueError(f"window {w.stamp_ns} has {len(w.input_points)} input sweeps, the model takes {n}")
    inputs = model_input([w.input_points for w in windows], device=device)
    loss_batch = collate_windows(windows, device=device, **collate_settings(config))
    return inputs, loss_batch


def uses_registration(config: Config) -> bool:
    """Whether training on ``config`` registers clusters: self-supervised with the registration term on."""
    return config.train.mode == "self_supervised" and config.loss.registration_weight > 0


def collate_settings(config: Config) -> dict:
    """The ``collate_windows`` keywords of a config: loss frames, grid, ego box and, when its term is on, the
    cluster registration."""
    loss = config.loss
    return dict(frames=loss.frames, grid=config.grid, ego_box=config.model.ego_box,
                registration=loss.registration if loss.registration_weight > 0 else None,
                frame_interval_s=loss.frame_interval_s)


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
    index = horizon_index(horizons_s, horizon)
    if index is None:
        raise ValueError(f"ground truth has horizons {tuple(horizons_s)}, the model predicts {horizon} s")
    return index


MOVING_M = 0.5  # supervised cell weighting: a cell moving more than this in the longest horizon is moving


@dataclass
class SampleBatch:
    """One training batch of ``TrainingSample``s: the model input, the crop (None = the full grid) and the
    targets of the configured mode (``loss`` for self-supervised, ``target``/``valid``/``weight`` supervised)."""

    inputs: ModelInput
    crop: Crop | None
    loss: LossBatch | None = None
    target: torch.Tensor | None = None
    valid: torch.Tensor | None = None
    weight: torch.Tensor | None = None


def crop_origins(samples: Sequence[TrainingSample], *, grid: GridConfig, size: int, source: str,
                 moving_share: float, rng: np.random.Generator) -> np.ndarray:
    """(B, 2) int64 crop origins (row, col): with probability ``moving_share`` centred on a random point that the
    label ``source`` calls dynamic (moving cells are rare; crops that hold them teach motion), else uniform."""
    h, w = grid.shape
    origins = np.empty((len(samples), 2), dtype=np.int64)
    for b, s in enumerate(samples):
        row, col = rng.integers(0, h - size + 1), rng.integers(0, w - size + 1)
        if rng.random() < moving_share:
            masks = s.window.frame_masks if source == "pseudo" else s.oracle_masks
            dynamic = np.flatnonzero(masks[0] == DYNAMIC)
            if len(dynamic):
                point = s.window.frame_points[0][rng.choice(dynamic)]
                r, c = grid.cell_of(point[None, :3])
                if r[0] >= 0:
                    row = int(np.clip(r[0] - size // 2 + rng.integers(-size // 4, size // 4 + 1), 0, h - size))
                    col = int(np.clip(c[0] - size // 2 + rng.integers(-size // 4, size // 4 + 1), 0, w - size))
        origins[b] = row, col
    return origins


def _in_window(points: np.ndarray, grid: GridConfig, origin: np.ndarray, size: int) -> np.ndarray:
    row, col = grid.cell_of(points)
    return (row >= origin[0]) & (row < origin[0] + size) & (col >= origin[1]) & (col < origin[1] + size)


def attach_registration(samples: Sequence[TrainingSample], config: Config, *,
                        cache: dict[tuple[str, str], np.ndarray] | None = None,
                        pool: Executor | None = None) -> list[TrainingSample]:
    """The samples with their cluster registration (``model.registration``) on the ``train.labels`` of each,
    computed once per sample when ``cache`` (keyed by sample key and label source) is given: a window's
    registration does not change between epochs, and augmentation rotates it with the points. ``pool``: worker
    processes that register the samples missing from the cache, all of the batch at once."""
    source = config.train.labels
    settings = collate_settings(config)
    keys = [(s.key, source) if s.key is not None and cache is not None else None for s in samples]
    found = [cache.get(key) if key is not None else None for key in keys]
    missing = [b for b, steps in enumerate(found) if steps is None]
    options = dict(frame_interval_s=settings["frame_interval_s"], config=settings["registration"])
    if pool is not None and missing:
        inputs = [_registration_inputs(samples[b].labelled(source), frames=settings["frames"], **options)
                  for b in missing]
        try:
            for b, steps in zip(missing, list(pool.map(partial(register_clusters, **options), *zip(*inputs)))):
                found[b] = steps
        except BrokenProcessPool as err:  # e.g. a script without a main guard, which spawned workers re-run
            warnings.warn(f"registration workers failed ({err}); registering on this thread", RuntimeWarning,
                          stacklevel=2)
    for b in missing:
        if found[b] is None:
            found[b] = register_window(samples[b].labelled(source), frames=settings["frames"], **options)
        if keys[b] is not None:
            cache[keys[b]] = found[b].astype(np.float16)  # 2 bytes a value: the cache holds every window
    return [dataclasses.replace(s, registered=steps.astype(np.float32)) for s, steps in zip(samples, found)]


def sample_batch(samples: Sequence[TrainingSample], config: Config, *, horizons_s: Sequence[float],
                 rng: np.random.Generator, device: str,
                 registration_cache: dict[tuple[str, str], np.ndarray] | None = None,
                 registration_pool: Executor | None = None) -> SampleBatch:
    """A batch of training samples as the trainer's mode and ``train`` settings want it: BEV augmentation, random
    crops (``crop_cells``), pseudo or oracle labels (``labels``) or ground truth (supervised); with the cluster
    registration term on, each sample's registration comes from ``registration_cache`` when it holds it, else from
    ``registration_pool``'s processes or this thread."""
    tc, grid = config.train, config.grid
    if tc.mode == "self_supervised" and config.loss.target_margin is not None:
        samples = [s.loss_frames_within(grid.grown(config.loss.target_margin)) for s in samples]
    if uses_registration(config):
        samples = attach_registration(samples, config, cache=registration_cache, pool=registration_pool)
    if tc.augment:
        samples = [augment_sample(s, int(rng.integers(NUM_TRANSFORMS)), grid=grid) for s in samples]
    crop = None
    if tc.crop_cells:
        origins = crop_origins(samples, grid=grid, size=tc.crop_cells, source=tc.labels,
                               moving_share=tc.moving_crop_share, rng=rng)
        crop = Crop(torch.from_numpy(origins).to(device), tc.crop_cells)
        # Points outside a sample's crop reach no output cell: leave them out here, on the prefetch thread.
        sweeps = [[p[_in_window(p, grid, o, tc.crop_cells)] for p in s.window.input_points]
                  for s, o in zip(samples, origins)]
    else:
        sweeps = [s.window.input_points for s in samples]
    inputs = model_input(sweeps, device=device)
    if tc.mode == "supervised":
        grids = [s.gt_grids(grid, horizons_s) for s in samples]
        target = torch.from_numpy(np.stack([np.moveaxis(d, -1, 1) for d, _, _ in grids])).to(device)
        valid = torch.from_numpy(np.stack([v for _, v, _ in grids])).to(device)
        foreground = torch.from_numpy(np.stack([f for _, _, f in grids])).to(device)
        weight = torch.where(foreground, 1.0, tc.background_weight).to(target.dtype)
        longest = list(horizons_s).index(max(horizons_s))
        weight = torch.where(target[:, longest].norm(dim=1) > MOVING_M, weight * tc.moving_weight, weight)
        if crop is not None:
            target, valid, weight = crop.crop_maps(target), crop.crop_maps(valid), crop.crop_maps(weight)
        return SampleBatch(inputs, crop, target=target, valid=valid, weight=weight)
    loss = collate_windows([s.labelled(tc.labels) for s in samples], registered=[s.registered for s in samples],
                           crop=crop, crop_targets=config.loss.chamfer_form == "symmetric_squared", device=device,
                           **collate_settings(config))
    return SampleBatch(inputs, crop, loss=loss)
