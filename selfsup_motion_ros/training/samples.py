"""Training samples of a prepared data set: a labelled window (the pseudo labels, the product's training signal)
together with what only a simulated or annotated scene can add, for the ladder's baselines and oracle rows:

- oracle labels: each frame's exact static/dynamic state and the moving objects' instance ids as rigid pieces,
  read from the ground-truth boxes (the ladder's "self-supervised with oracle labels" row);
- ground-truth cell motion of the current sweep (the supervised row), stored sparsely: only valid, non-empty cells.

A scene's samples live in one shard file (``SampleShard``); shards are written whole or not at all.
"""

from __future__ import annotations

import dataclasses
import json
import os
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from selfsup_motion_ros.core.bev import GridConfig
from selfsup_motion_ros.core.geometry import invert_se3
from selfsup_motion_ros.core.types import BoxSet, NS_PER_S, horizon_index
from selfsup_motion_ros.data.gt_motion import boxes_at_horizons, gt_bev_motion, interpolate_boxes
from selfsup_motion_ros.labels.mask import DYNAMIC, STATIC
from selfsup_motion_ros.labels.quality import BACKGROUND, point_instances
from selfsup_motion_ros.labels.window import LabelledWindow
from selfsup_motion_ros.training.config import LABEL_SOURCES

GT_HORIZONS_S = (0.5, 1.0, -0.5)


@dataclass
class TrainingSample:
    """One labelled window with its oracle labels and ground-truth cell motion.

    Attributes:
        window: the labelled window (pseudo labels).
        oracle_masks: per loss frame (N_k,) int8 static (0) / dynamic (1) from the boxes (moving = faster than the
            data set's moving speed).
        oracle_pieces: (N_0,) int32 rigid piece of each frame-0 point: a dense id per moving object, -1 elsewhere.
        gt_cells: (C,) int64 linear cells (row * W + col) with valid ground truth in the current sweep.
        gt_displacement: (C, K, 2) float32 displacement [m] of those cells at ``GT_HORIZONS_S``.
        gt_foreground: (C,) bool cells whose majority is an object.
        gt_grid: the grid the ground truth was made on (the data set's).
        key: where the sample was read from (``shard path:index``), for caches; None for samples made in memory.
        registered: (N_kept, 2) cluster registration of the frame-0 points not labelled "ignore"
            (``batches.register_window``), attached by the batch maker before augmentation so that augmentation
            moves it with the points.
    """

    window: LabelledWindow
    oracle_masks: list[np.ndarray]
    oracle_pieces: np.ndarray
    gt_cells: np.ndarray
    gt_displacement: np.ndarray
    gt_foreground: np.ndarray
    gt_grid: GridConfig = GridConfig()
    key: str | None = None
    registered: np.ndarray | None = None

    @classmethod
    def from_window(cls, window: LabelledWindow) -> TrainingSample:
        """A sample of a window that comes without ground truth (online, from the replay buffer), so that it takes
        the same crops and augmentation as the prepared data set's: pseudo labels only, the oracle labels and the
        ground truth empty."""
        return cls(window=window, oracle_masks=[], oracle_pieces=np.zeros(0, np.int32),
                   gt_cells=np.zeros(0, np.int64), gt_displacement=np.zeros((0, len(GT_HORIZONS_S), 2), np.float32),
                   gt_foreground=np.zeros(0, bool))

    @property
    def stamp_ns(self) -> int:
        return self.window.stamp_ns

    def labelled(self, source: str) -> LabelledWindow:
        """The window with ``pseudo`` (as labelled) or ``oracle`` masks and pieces."""
        if source == "pseudo":
            return self.window
        if source == "oracle":
            return dataclasses.replace(self.window, frame_masks=list(self.oracle_masks), pieces=self.oracle_pieces)
        raise ValueError(f"label source must be one of {LABEL_SOURCES}, got {source!r}")

    def loss_frames_within(self, crop: GridConfig) -> TrainingSample:
        """The sample with the points of every loss frame but the current one (frame 0), their masks and oracle
        masks, cut to ``crop`` (in the current ego frame, where the window holds them); frame 0 and the inputs as
        they are."""
        w = self.window
        keep = [crop.in_crop(p) for p in w.frame_points[1:]]

        def cut(arrays: list[np.ndarray]) -> list[np.ndarray]:  # [] stays [] (online: no oracle masks)
            return arrays[:1] + [a[m] for a, m in zip(arrays[1:], keep)]

        window = dataclasses.replace(w, frame_points=cut(w.frame_points), frame_masks=cut(w.frame_masks))
        return dataclasses.replace(self, window=window, oracle_masks=cut(self.oracle_masks))

    def gt_grids(self, grid: GridConfig, horizons_s: Sequence[float]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Dense ground truth at the model's horizons: (K, H, W, 2) displacement [m], (H, W) valid (non-empty and
        valid) and (H, W) foreground.

        On a coarser grid than the data set's (same extent, cells an integer multiple), each cell is foreground when
        most of its valid finer cells are, and takes the mean displacement of the finer cells of that majority: an
        approximation of the majority rule for training the supervised baseline; evaluation computes its ground
        truth on the model's own grid from the boxes.
        """
        index = [_horizon_index(h) for h in horizons_s]
        cells, displacement, foreground = self.gt_cells, self.gt_displacement[:, index], self.gt_foreground
        if grid != self.gt_grid:
            cells, displacement, foreground = _coarsen(cells, displacement, foreground, self.gt_grid, grid)
        h, w = grid.shape
        dense = np.zeros((len(index), h * w, 2), np.float32)
        dense[:, cells] = np.moveaxis(displacement, 1, 0)
        valid = np.zeros(h * w, bool)
        valid[cells] = True
        fg = np.zeros(h * w, bool)
        fg[cells] = foreground
        return dense.reshape(len(index), h, w, 2), valid.reshape(h, w), fg.reshape(h, w)


def _coarsen(cells: np.ndarray, displacement: np.ndarray, foreground: np.ndarray, fine: GridConfig,
             coarse: GridConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    factor = coarse.cell_size / fine.cell_size
    if (fine.x_range, fine.y_range) != (coarse.x_range, coarse.y_range) or abs(factor - round(factor)) > 1e-9 \
            or round(factor) < 1:
        raise ValueError(f"ground truth on {fine} cannot be brought to {coarse}: the grids must cover the same "
                         f"extent with cells an integer multiple of {fine.cell_size} m")
    f = int(round(factor))
    rows, cols = np.divmod(cells, fine.width)
    coarse_cells = (rows // f) * coarse.width + cols // f
    unique, inverse, counts = np.unique(coarse_cells, return_inverse=True, return_counts=True)
    votes = np.bincount(inverse, weights=foreground.astype(np.float64), minlength=len(unique))
    majority = votes * 2 >= counts
    # The majority's cells only: averaging a car's moving cells with the static ground beside it would give the
    # coarse cell a motion that neither has.
    of_majority = foreground == majority[inverse]
    sums = np.zeros((len(unique),) + displacement.shape[1:], np.float64)
    np.add.at(sums, inverse[of_majority], displacement[of_majority])
    kept = np.bincount(inverse[of_majority], minlength=len(unique))
    return unique, (sums / kept[:, None, None]).astype(np.float32), majority


def _horizon_index(horizon_s: float) -> int:
    index = horizon_index(GT_HORIZONS_S, horizon_s)
    if index is None:
        raise ValueError(f"the data set's ground truth has horizons {GT_HORIZONS_S}, not {horizon_s} s")
    return index


def oracle_labels(window: LabelledWindow, box_sets: Sequence[BoxSet], *, box_margin: float,
                  moving_speed: float = 1.0, tolerance_ns: int = NS_PER_S // 1000
                  ) -> tuple[list[np.ndarray], np.ndarray]:
    """Exact static/dynamic masks of every loss frame and moving-object pieces of frame 0.

    Each frame's points (in the window's current ego frame) are tested against the boxes at that frame's stamp,
    each box owning the points ``box_margin`` [m] outside it (``eval.box_margin_m``).
    """
    T_map_now = window.frame_poses[0]
    masks: list[np.ndarray] = []
    piece_of: dict[str, int] = {}
    pieces = np.full(len(window.frame_points[0]), -1, np.int32)
    for k, (points, stamp) in enumerate(zip(window.frame_points, window.frame_stamps_ns)):
        boxes = interpolate_boxes(box_sets, int(stamp), tolerance_ns=tolerance_ns)
        instance, moving, _ = point_instances(points, T_map_now, boxes, moving_speed=moving_speed, margin=box_margin)
        masks.append(np.where(moving, DYNAMIC, STATIC).astype(np.int8))
        if k == 0:
            for row in np.flatnonzero(moving & (instance != BACKGROUND)):
                pieces[row] = piece_of.setdefault(instance[row], len(piece_of))
    return masks, pieces


def make_sample(window: LabelledWindow, box_sets: Sequence[BoxSet], grid: GridConfig, *, box_margin: float,
                moving_speed: float = 1.0, tolerance_ns: int = NS_PER_S // 1000) -> TrainingSample:
    """A ``TrainingSample`` of a labelled window of a bag whose ground-truth boxes are ``box_sets`` (stamp order);
    a box owns the points ``box_margin`` [m] outside it (``eval.box_margin_m``).

    Raises:
        ValueError: when the boxes do not cover the window's frames or its 1 s horizon.
    """
    masks, pieces = oracle_labels(window, box_sets, box_margin=box_margin, moving_speed=moving_speed,
                                  tolerance_ns=tolerance_ns)
    now = interpolate_boxes(box_sets, window.stamp_ns, tolerance_ns=tolerance_ns)
    later = boxes_at_horizons(box_sets, window.stamp_ns, GT_HORIZONS_S, tolerance_ns=tolerance_ns)
    gt = gt_bev_motion(window.frame_points[0], now, later, invert_se3(window.frame_poses[0]), grid, GT_HORIZONS_S,
                       box_margin=box_margin)
    cells = np.flatnonzero((gt.valid & gt.non_empty).ravel())
    displacement = gt.displacement.reshape(len(GT_HORIZONS_S), -1, 2)[:, cells]
    return TrainingSample(window=window, oracle_masks=masks, oracle_pieces=pieces, gt_cells=cells.astype(np.int64),
                          gt_displacement=np.ascontiguousarray(np.moveaxis(displacement, 0, 1), np.float32),
                          gt_foreground=(gt.instance.ravel()[cells] > 0), gt_grid=grid)


class SampleShard:
    """The samples of one scene in one uncompressed .npz file, read lazily by index.

    ``write`` goes to a temporary file that is renamed into place once complete, so a shard that exists is whole.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        try:
            self._archive = np.load(self.path, allow_pickle=False)
            self._count = int(self._archive["count"])
            # Shards name the grid of their ground truth; the first ones did not and were made on the default grid.
            grid = json.loads(str(self._archive["info_grid"])) if "info_grid" in self._archive.files else {}
            self.grid = GridConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in grid.items()})
        except (OSError, ValueError, KeyError, zipfile.BadZipFile) as err:
            raise ValueError(f"{self.path}: not a sample shard ({err})") from err

    def __len__(self) -> int:
        return self._count

    def __getitem__(self, i: int) -> TrainingSample:
        if not 0 <= i < self._count:
            raise IndexError(f"{self.path} holds {self._count} samples, asked for {i}")
        a = self._archive
        window = LabelledWindow.from_bytes(a[f"window_{i}"].tobytes())
        bounds = np.r_[0, np.cumsum([len(p) for p in window.frame_points])]
        flat = a[f"oracle_masks_{i}"]
        return TrainingSample(window=window, oracle_masks=[flat[bounds[k]:bounds[k + 1]] for k in range(len(bounds) - 1)],
                              oracle_pieces=a[f"oracle_pieces_{i}"], gt_cells=a[f"gt_cells_{i}"].astype(np.int64),
                              gt_displacement=a[f"gt_displacement_{i}"].astype(np.float32),
                              gt_foreground=a[f"gt_foreground_{i}"], gt_grid=self.grid, key=f"{self.path}:{i}")

    @property
    def info(self) -> dict[str, str]:
        """What the shard was written with (``write``'s ``info``, e.g. its seed or its bag's path)."""
        return {k[len("info_"):]: str(self._archive[k]) for k in self._archive.files
                if k.startswith("info_") and k != "info_grid"}

    def close(self) -> None:
        self._archive.close()

    @staticmethod
    def write(path: str | Path, samples: Sequence[TrainingSample], *, info: Mapping[str, str] | None = None) -> Path:
        """Write ``samples`` as a shard at ``path`` atomically (temporary file, fsync, rename)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays: dict[str, np.ndarray] = {"count": np.array(len(samples))}
        if samples:
            arrays["info_grid"] = np.array(json.dumps(dataclasses.asdict(samples[0].gt_grid)))
        for key, value in (info or {}).items():
            arrays[f"info_{key}"] = np.array(str(value))
        for i, s in enumerate(samples):
            arrays[f"window_{i}"] = np.frombuffer(s.window.to_bytes(), dtype=np.uint8)
            arrays[f"oracle_masks_{i}"] = np.concatenate(s.oracle_masks).astype(np.int8)
            arrays[f"oracle_pieces_{i}"] = s.oracle_pieces.astype(np.int32)
            arrays[f"gt_cells_{i}"] = s.gt_cells.astype(np.int32)
            arrays[f"gt_displacement_{i}"] = s.gt_displacement.astype(np.float16)
            arrays[f"gt_foreground_{i}"] = s.gt_foreground.astype(bool)
        tmp = path.with_name(f".{path.name}.tmp")
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        return path


class SampleDataset:
    """Every sample of the shards in one or more directories (or shard files), by global index."""

    def __init__(self, paths: Sequence[str | Path]) -> None:
        files: list[Path] = []
        for p in map(Path, paths):
            if p.is_dir():
                files += sorted(p.glob("*.npz"))
            elif p.is_file():
                files.append(p)
            else:
                raise FileNotFoundError(f"no sample shard or directory at {p}")
        if not files:
            raise ValueError(f"no sample shards (*.npz) in {[str(p) for p in paths]}")
        self.shards = [SampleShard(f) for f in files]
        self._index = [(s, i) for s, shard in enumerate(self.shards) for i in range(len(shard))]

    def __len__(self) -> int:
        return len(self._index)

    def load(self, indices: Sequence[int]) -> list[TrainingSample]:
        return [self.shards[s][i] for s, i in (self._index[int(j)] for j in indices)]

    def close(self) -> None:
        for shard in self.shards:
            shard.close()
