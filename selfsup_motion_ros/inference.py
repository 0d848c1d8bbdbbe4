"""BEV motion for one sweep from a checkpoint: the one prediction path of the predictor node and of ``eval``.

Both call ``MotionPredictor.predict`` with the input frames that ``core.sweep_history`` assembles, so a published
BevFlowGrid and the offline evaluation of the same sweep and checkpoint are the same numbers.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from selfsup_motion_ros.config import Config, load_config
from selfsup_motion_ros.core.bev_motion import BevMotion
from selfsup_motion_ros.core.config import merge_mappings
from selfsup_motion_ros.labels.ground import ground_cells
from selfsup_motion_ros.model.builder import BevMotionModel, ZeroFlowModel, model_for
from selfsup_motion_ros.model.export import prepare_for_inference
from selfsup_motion_ros.model.inputs import keep_mask, linear_cells, pack_sweeps
from selfsup_motion_ros.model.onnx_export import OnnxRuntimeModel
from selfsup_motion_ros.training.checkpoint import load_checkpoint

PRECISIONS = ("fp32", "bf16", "int8")
RUNTIMES = ("torch", "onnxruntime")


@dataclass(frozen=True)
class InferenceSettings:
    """How the network runs at inference.

    Attributes:
        runtime: ``torch`` (eager) or ``onnxruntime`` (the exported graph, ``model.onnx_export``; fp32, CPU).
        precision: ``fp32`` (exact), ``bf16`` (autocast of the backbone; ~1e-2 m from fp32, faster on AMX CPUs)
            or ``int8`` (onnxruntime only: the network quantised after training, calibrated on real sweeps that
            ``MotionPredictor`` takes; docs/benchmarks.md).
        fold_bn: fold BatchNorm into the convolutions (exact up to float rounding).
        channels_last: channels-last convolution weights and activations.
        device: ``cpu`` or ``cuda``.
        num_threads: ONNX Runtime intra-op threads (0 = its default; torch's are set by the caller).
    """

    runtime: str = "torch"
    precision: str = "fp32"
    fold_bn: bool = True
    channels_last: bool = False
    device: str = "cpu"
    num_threads: int = 0

    def __post_init__(self) -> None:
        if self.precision not in PRECISIONS:
            raise ValueError(f"inference precision must be one of {PRECISIONS}, got {self.precision!r}")
        if self.runtime not in RUNTIMES:
            raise ValueError(f"inference runtime must be one of {RUNTIMES}, got {self.runtime!r}")
        if self.runtime == "onnxruntime" and (self.precision == "bf16" or self.device != "cpu"):
            raise ValueError(f"the onnxruntime runtime runs fp32 or int8 on the CPU, got precision "
                             f"{self.precision!r} and device {self.device!r}")
        if self.precision == "int8" and self.runtime != "onnxruntime":
            raise ValueError(f"int8 runs in the onnxruntime runtime, got runtime {self.runtime!r}")
        if self.num_threads < 0:
            raise ValueError(f"inference num_threads must be >= 0, got {self.num_threads}")


class MotionPredictor:
    """A trained model ready to predict: (input frames of one sweep) -> ``BevMotion``.

    ``calibration``: input frames of real sweeps (each as ``predict`` takes them) that an int8 network is
    calibrated on; required for ``precision: int8``, unused otherwise.
    """

    def __init__(self, model: BevMotionModel, *, config: Config, checkpoint_id: str,
                 settings: InferenceSettings = InferenceSettings(),
                 calibration: Sequence[list[np.ndarray]] = ()) -> None:
        self.config = config
        self.checkpoint_id = checkpoint_id
        self.settings = settings
        self.input_offsets_s = config.model.input_offsets_s
        model = model.to(settings.device).eval()
        self.trained_model = model
        if isinstance(model, ZeroFlowModel):  # the baseline has no network to speed up
            self._model = model
        elif settings.runtime == "onnxruntime":
            if settings.precision == "int8" and not calibration:
                raise ValueError("int8 inference needs calibration sweeps (input frames of real sweeps), got none")
            inputs = [pack_sweeps([frames]) for frames in calibration] if settings.precision == "int8" else []
            self._model = OnnxRuntimeModel(model, num_threads=settings.num_threads, calibration=inputs)
        else:
            self._model = prepare_for_inference(
                model, dtype=torch.bfloat16 if settings.precision == "bf16" else torch.float32,
                channels_last=settings.channels_last, fold_bn=settings.fold_bn)

    @classmethod
    def from_checkpoint(cls, path: str | Path, *, settings: InferenceSettings = InferenceSettings(),
                        overrides: dict | None = None,
                        calibration: Sequence[list[np.ndarray]] = ()) -> MotionPredictor:
        """Rebuild the model a checkpoint was trained with (its own config, with ``overrides`` laid over it: keys
        that act at inference, such as ``model.state_threshold``) and load its weights (``calibration``: int8)."""
        checkpoint = load_checkpoint(path, map_location="cpu")
        config = load_config(overrides=merge_mappings(checkpoint.config, overrides or {}))
        model = model_for(config.model, config.grid, zero_flow=config.train.mode == "zero")
        model.load_state_dict(checkpoint.model_state)
        return cls(model, config=config, checkpoint_id=checkpoint.checkpoint_id, settings=settings,
                   calibration=calibration)

    def with_settings(self, settings: InferenceSettings, *,
                      calibration: Sequence[list[np.ndarray]] = ()) -> MotionPredictor:
        """The same trained model on another inference path (runtime, precision; ``calibration`` for int8)."""
        return MotionPredictor(self.trained_model, config=self.config, checkpoint_id=self.checkpoint_id,
                               settings=settings, calibration=calibration)

    def _kept_cells(self, current: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The (P, 4) float32 points of the current sweep the model sees (inside the crop, off the ego) and their
        (P,) linear cells, by the encoder's own tests."""
        grid = self.config.grid
        points = torch.from_numpy(np.ascontiguousarray(current[:, :4], dtype=np.float32))
        rows = torch.nonzero(keep_mask(points, grid=grid, ego_box=self.config.model.ego_box)).flatten()
        kept = points.index_select(0, rows)
        return kept.numpy(), linear_cells(kept, grid=grid).numpy()

    def ground_cells(self, current: np.ndarray) -> np.ndarray:
        """(H, W) bool: cells that ``model.ground_still_share`` holds still (all False when it is 0)."""
        return self._cell_states(current)[1]

    def _cell_states(self, current: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(H, W) bool non-empty cells and ground cells of the current sweep, from one crop of it."""
        grid, share = self.config.grid, self.config.model.ground_still_share
        kept, cells = self._kept_cells(current)
        occupied = np.zeros(grid.height * grid.width, bool)
        occupied[cells] = True
        if share == 0:
            return occupied.reshape(grid.shape), np.zeros(grid.shape, bool)
        ground = ground_cells(kept, cells, grid.height * grid.width, share=share, config=self.config.labels.ground)
        return occupied.reshape(grid.shape), ground.reshape(grid.shape)

    def hold_ground_still(self, displacement: np.ndarray, current: np.ndarray) -> np.ndarray:
        """The (K, H, W, 2) network displacement [m] with the ``ground_cells`` of the current sweep set to zero."""
        return _held_still(displacement, self.ground_cells(current))

    def predict(self, frames: list[np.ndarray], *, stamp_ns: int, frame_id: str) -> BevMotion:
        """BEV motion from the input frames (oldest first, each (N, 4) in the current ego frame)."""
        if len(frames) != len(self.input_offsets_s):
            raise ValueError(f"model takes {len(self.input_offsets_s)} input sweeps "
                             f"(offsets {self.input_offsets_s} s), got {len(frames)}")
        points, frame_index = pack_sweeps([frames], device=self.settings.device)
        with torch.inference_mode():
            flow = self._model(points, frame_index, 1)[0]  # (K, 2, H, W)
        occupied, ground = self._cell_states(frames[-1])
        displacement = _held_still(flow.permute(0, 2, 3, 1).float().cpu().numpy(), ground)
        return BevMotion(stamp_ns=stamp_ns, frame_id=frame_id, grid=self.config.grid,
                         horizons_s=tuple(self._model.horizons_s), displacement=np.ascontiguousarray(displacement),
                         valid=occupied, checkpoint_id=self.checkpoint_id)


def _held_still(displacement: np.ndarray, still: np.ndarray) -> np.ndarray:
    """(K, H, W, 2) displacement [m] with the (H, W) ``still`` cells at zero (a copy when any is)."""
    if still.any():
        displacement = displacement.copy()
        displacement[:, still] = 0.0
    return displacement


def warm_up_frames(config: Config, *, points: int = 2000) -> list[np.ndarray]:
    """Input frames of uniformly spread points over the grid (a fixed seed): for warm-up and timing runs."""
    rng = np.random.default_rng(0)
    grid = config.grid
    frame = np.c_[rng.uniform(grid.x_range[0], grid.x_range[1], (points, 1)),
                  rng.uniform(grid.y_range[0], grid.y_range[1], (points, 1)),
                  rng.uniform(-1.5, 0.5, (points, 1)), rng.random((points, 1))].astype(np.float32)
    return [frame] * config.model.num_frames


def path_name(settings: InferenceSettings) -> str:
    """The inference path ``fastest_runtime`` times: ``torch``, ``torch_channels_last`` or ``onnxruntime``."""
    return f"{settings.runtime}_channels_last" if settings.runtime == "torch" and settings.channels_last \
        else settings.runtime


def candidate_paths(settings: InferenceSettings) -> dict[str, InferenceSettings]:
    """The inference paths ``fastest_runtime`` chooses among for ``settings``' precision and device, by
    ``path_name``: torch with contiguous and with channels-last convolutions, and ONNX Runtime where it runs them."""
    paths = {}
    for runtime, channels_last in (("torch", False), ("torch", True), ("onnxruntime", False)):
        try:
            candidate = dataclasses.replace(settings, runtime=runtime, channels_last=channels_last)
        except ValueError:  # e.g. onnxruntime for bf16
            continue
        paths[path_name(candidate)] = candidate
    return paths


def fastest_runtime(predictor: MotionPredictor, *, frames: list[np.ndarray] | None = None, repeats: int = 7,
                    warm_ups: int = 2) -> tuple[MotionPredictor, dict[str, float]]:
    """``predictor``'s model on the inference path that predicts fastest on this machine: each path (torch with
    contiguous or channels-last convolutions, ONNX Runtime) that can run its precision and device is warmed up
    ``warm_ups`` times, then all are timed round-robin ``repeats`` times (so each sees the same machine load) on
    ``frames`` (the model's input sweeps, oldest first, each (N, 4); default ``warm_up_frames``). Returns the
    fastest predictor and each path's median time [ms] by ``path_name``. Which one is faster depends on the CPU,
    the model's size and the sweeps (ONNX Runtime won on 2,000 uniform points and lost on real 64-beam sweeps;
    channels-last won on the CPU model and lost on the paper-sized one), so it is measured on the rig's own sweeps
    where they are at hand."""
    candidates = {name: predictor if settings == predictor.settings else predictor.with_settings(settings)
                  for name, settings in candidate_paths(predictor.settings).items()}
    timed = frames if frames is not None else warm_up_frames(predictor.config)
    for candidate in candidates.values():
        for _ in range(warm_ups):  # the first calls on a new input size allocate
            candidate.predict(timed, stamp_ns=0, frame_id="base_link")
    times: dict[str, list[float]] = {runtime: [] for runtime in candidates}
    for _ in range(repeats):
        for runtime, candidate in candidates.items():
            started = time.perf_counter()
            candidate.predict(timed, stamp_ns=0, frame_id="base_link")
            times[runtime].append(time.perf_counter() - started)
    timings = {runtime: round(float(np.median(t)) * 1e3, 2) for runtime, t in times.items()}
    return candidates[min(timings, key=timings.get)], timings
