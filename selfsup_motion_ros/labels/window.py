"""The labelled window: everything the losses and the model input need for one training sample.

Frame 0 is the current sweep at ``stamp_ns``; the other frames are the predicted set (default -0.5, +0.5, +1.0 s).
All points are in the current ego frame (base_link at ``stamp_ns``), cropped to the BEV grid there. Masks: 0 static, 1 dynamic, -1 ignore (excluded
from both losses). ``pieces`` are rigid piece ids of frame 0's points (-1 = none).
"""

from __future__ import annotations

import io
import json
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from selfsup_motion_ros.core.checks import InputError
from selfsup_motion_ros.core.types import NS_PER_S
from selfsup_motion_ros.labels.mask import DYNAMIC, STATIC

FORMAT = "selfsup_motion_ros.labelled_window"
VERSION = 1
_XYZ_STEP_M = 0.01  # xyz stored as int16 centimetres: +-327 m, error <= 5 mm, far below the 0.25 m cells
_INT16_MAX = np.iinfo(np.int16).max
_FLOAT16_MAX = float(np.finfo(np.float16).max)


def _compact_intensity(intensity: np.ndarray) -> np.ndarray:
    """float16 when every value fits it (nuScenes' 0-255 does), else float32: a LiDAR's raw 16-bit return strength
    (up to 65535) would overflow float16 to inf. ``from_bytes`` reads either."""
    fits = intensity.size == 0 or float(np.abs(intensity).max()) <= _FLOAT16_MAX
    return intensity.astype(np.float16 if fits else np.float32)


@dataclass
class LabelledWindow:
    """One window of labelled sweeps.

    Attributes:
        stamp_ns: stamp of the current sweep.
        frame_offsets: (F,) float64 nominal offset of each loss frame from the current sweep [s]; frame 0 is 0.
        frame_stamps_ns: (F,) int64 stamp of each frame's sweep.
        frame_points: F arrays (N_k, 4) float32 x, y, z [m] (current ego frame), intensity.
        frame_masks: F arrays (N_k,) int8 static (0) / dynamic (1) / ignore (-1).
        pieces: (N_0,) int32 rigid piece id of frame 0's points, -1 = none.
        frame_poses: (F, 4, 4) float64 ego pose T_map_base of each frame.
        input_offsets: (I,) float64 offsets of the model's input keyframes, oldest first [s].
        input_stamps_ns: (I,) int64 stamps of the input sweeps.
        input_points: I arrays (M_j, 4) float32 in the current ego frame.
        input_poses: (I, 4, 4) float64 T_map_base of each input sweep.
    """

    stamp_ns: int
    frame_offsets: np.ndarray
    frame_stamps_ns: np.ndarray
    frame_points: list[np.ndarray]
    frame_masks: list[np.ndarray]
    pieces: np.ndarray
    frame_poses: np.ndarray
    input_offsets: np.ndarray
    input_stamps_ns: np.ndarray
    input_points: list[np.ndarray]
    input_poses: np.ndarray

    def __post_init__(self) -> None:
        f, i = len(self.frame_offsets), len(self.input_offsets)
        if f == 0 or self.frame_offsets[0] != 0:
            raise InputError(f"frame_offsets must start with 0, got {list(self.frame_offsets)}")
        for name, n in (("frame_stamps_ns", f), ("frame_points", f), ("frame_masks", f), ("frame_poses", f),
                        ("input_stamps_ns", i), ("input_points", i), ("input_poses", i)):
            if len(getattr(self, name)) != n:
                raise InputError(f"window {self.stamp_ns}: {name} has {len(getattr(self, name))} entries, "
                                 f"expected {n}")
        for k, (pts, mask) in enumerate(zip(self.frame_points, self.frame_masks)):
            if pts.ndim != 2 or pts.shape[1] != 4 or mask.shape != (len(pts),):
                raise InputError(f"window {self.stamp_ns}: frame {k} has points {pts.shape} and mask {mask.shape}")
        if self.pieces.shape != (len(self.frame_points[0]),):
            raise InputError(f"window {self.stamp_ns}: pieces {self.pieces.shape} do not match frame 0's "
                             f"{len(self.frame_points[0])} points")

    @classmethod
    def from_steps(cls, frames: Mapping[int, tuple[np.ndarray, np.ndarray]], *, pieces: np.ndarray,
                   frame_interval_s: float = 0.5, stamp_ns: int = 0,
                   input_points: Sequence[np.ndarray] = ()) -> LabelledWindow:
        """A window of given loss frames, for synthetic scenes (tests, benchmarks): ``frames`` maps a step t (frame
        offset t * ``frame_interval_s``; 0 = current sweep) to (N_t, 3+) points [m] in the current ego frame and
        (N_t,) bool dynamic masks; ``pieces`` (N_0,) int; poses identity, intensity 0 where the points lack it.
        ``input_points`` are the model's input sweeps, oldest first, their offsets one interval apart."""
        if 0 not in frames:
            raise InputError(f"a window needs frame 0 (the current sweep), got steps {sorted(frames)}")
        steps = [0, *(t for t in frames if t != 0)]

        def with_intensity(points: np.ndarray) -> np.ndarray:
            points = np.asarray(points, np.float32)
            return points if points.shape[1] >= 4 else np.c_[points, np.zeros((len(points), 1), np.float32)]

        frame_offsets = np.asarray(steps, np.float64) * frame_interval_s
        input_offsets = (np.arange(len(input_points), dtype=np.float64) - (len(input_points) - 1)) * frame_interval_s

        def stamps(offsets: np.ndarray) -> np.ndarray:
            return stamp_ns + np.round(offsets * NS_PER_S).astype(np.int64)

        return cls(stamp_ns=stamp_ns, frame_offsets=frame_offsets, frame_stamps_ns=stamps(frame_offsets),
                   frame_points=[with_intensity(frames[t][0])[:, :4] for t in steps],
                   frame_masks=[np.where(np.asarray(frames[t][1], bool), DYNAMIC, STATIC).astype(np.int8)
                                for t in steps],
                   pieces=np.asarray(pieces, np.int32), frame_poses=np.tile(np.eye(4), (len(steps), 1, 1)),
                   input_offsets=input_offsets, input_stamps_ns=stamps(input_offsets),
                   input_points=[with_intensity(p)[:, :4] for p in input_points],
                   input_poses=np.tile(np.eye(4), (len(input_points), 1, 1)))

    @property
    def num_frames(self) -> int:
        """Number of loss frames F (frame 0 included)."""
        return len(self.frame_offsets)

    def static_points(self, k: int) -> np.ndarray:
        """(S, 4) float32 points of frame ``k`` labelled static."""
        return self.frame_points[k][self.frame_masks[k] == STATIC]

    def dynamic_points(self, k: int) -> np.ndarray:
        """(D, 4) float32 points of frame ``k`` labelled dynamic."""
        return self.frame_points[k][self.frame_masks[k] == DYNAMIC]

    def to_bytes(self, *, compress: bool = False) -> bytes:
        """Compact bytes (an .npz archive with a JSON header naming the format and version).

        Sweeps shared by frames and inputs (same stamp, same points) are stored once; xyz as int16 centimetres,
        intensity as float16 where it fits.
        """
        sweeps: list[np.ndarray] = []
        stamps: list[int] = []

        def sweep_index(stamp: int, pts: np.ndarray) -> int:
            for j, (s, p) in enumerate(zip(stamps, sweeps)):
                if s == stamp and p.shape == pts.shape and np.array_equal(p, pts):
                    return j
            stamps.append(int(stamp))
            sweeps.append(pts)
            return len(sweeps) - 1

        frame_ref = [sweep_index(s, p) for s, p in zip(self.frame_stamps_ns, self.frame_points)]
        input_ref = [sweep_index(s, p) for s, p in zip(self.input_stamps_ns, self.input_points)]
        all_points = np.concatenate(sweeps) if sweeps else np.zeros((0, 4), np.float32)
        xyz = np.round(all_points[:, :3] / _XYZ_STEP_M)
        if xyz.size and np.abs(xyz).max() > _INT16_MAX:
            raise InputError(f"window {self.stamp_ns}: a point at {np.abs(all_points[:, :3]).max():.1f} m is past "
                             f"the {_INT16_MAX * _XYZ_STEP_M:.0f} m that the format stores")
        header = {"format": FORMAT, "version": VERSION, "stamp_ns": int(self.stamp_ns)}
        arrays = {
            "header": np.frombuffer(json.dumps(header).encode(), dtype=np.uint8),
            "sweep_sizes": np.array([len(p) for p in sweeps], dtype=np.int64),
            "sweep_stamps_ns": np.array(stamps, dtype=np.int64),
            "xyz_cm": xyz.astype(np.int16),
            "intensity": _compact_intensity(all_points[:, 3]),
            "frame_offsets": np.asarray(self.frame_offsets, dtype=np.float64),
            "frame_sweep": np.array(frame_ref, dtype=np.int64),
            "frame_masks": np.concatenate(self.frame_masks).astype(np.int8),
            "pieces": self.pieces.astype(np.int32),
            "frame_poses": np.asarray(self.frame_poses, dtype=np.float64),
            "input_offsets": np.asarray(self.input_offsets, dtype=np.float64),
            "input_sweep": np.array(input_ref, dtype=np.int64),
            "input_poses": np.asarray(self.input_poses, dtype=np.float64),
        }
        buf = io.BytesIO()
        (np.savez_compressed if compress else np.savez)(buf, **arrays)
        return buf.getvalue()

    @classmethod
    def from_bytes(cls, data: bytes) -> LabelledWindow:
        """Inverse of ``to_bytes``; raises ValueError for another format or an unknown version."""
        try:
            archive = np.load(io.BytesIO(data), allow_pickle=False)
            header = json.loads(archive["header"].tobytes().decode())
        except (OSError, ValueError, KeyError, zipfile.BadZipFile) as err:
            raise InputError(f"not a labelled window ({len(data)} bytes): {err}") from err
        if header.get("format") != FORMAT or header.get("version") != VERSION:
            raise InputError(f"labelled window format {header.get('format')!r} version {header.get('version')!r} "
                             f"is not {FORMAT!r} version {VERSION}")
        bounds = np.r_[0, np.cumsum(archive["sweep_sizes"])]
        points = np.concatenate([archive["xyz_cm"].astype(np.float32) * np.float32(_XYZ_STEP_M),
                                 archive["intensity"].astype(np.float32)[:, None]], axis=1)
        sweeps = [points[bounds[j]:bounds[j + 1]] for j in range(len(bounds) - 1)]
        stamps = archive["sweep_stamps_ns"]
        frame_ref, input_ref = archive["frame_sweep"], archive["input_sweep"]
        frame_points = [sweeps[j] for j in frame_ref]
        mask_bounds = np.r_[0, np.cumsum([len(p) for p in frame_points])]
        masks = archive["frame_masks"]
        return cls(
            stamp_ns=int(header["stamp_ns"]),
            frame_offsets=archive["frame_offsets"],
            frame_stamps_ns=stamps[frame_ref],
            frame_points=frame_points,
            frame_masks=[masks[mask_bounds[k]:mask_bounds[k + 1]] for k in range(len(frame_points))],
            pieces=archive["pieces"],
            frame_poses=archive["frame_poses"],
            input_offsets=archive["input_offsets"],
            input_stamps_ns=stamps[input_ref],
            input_points=[sweeps[j] for j in input_ref],
            input_poses=archive["input_poses"],
        )
