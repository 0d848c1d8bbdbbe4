"""Recent LiDAR sweeps with their sensor poses, and the model's input frames for a given sweep.

The model sees the sweeps at fixed offsets before the current one (paper: -1.0, -0.5, 0 s), each moved into the
current ego frame (base_link at the current sweep's stamp). The predictor node, the offline evaluation and the window
builder all assemble those frames here, so online and offline inputs are identical.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass

import numpy as np

from selfsup_motion_ros.core.geometry import invert_se3, transform_points
from selfsup_motion_ros.core.checks import InputError
from selfsup_motion_ros.core.pose_buffer import PoseBuffer
from selfsup_motion_ros.core.types import NS_PER_S, Sweep


class SweepOrderError(InputError):
    """A sweep older than the newest one of the history, within one pass (no time jump was announced)."""


@dataclass
class PosedSweep:
    """A sweep with ``T_map_sensor`` (4, 4), the pose of its sensor frame in the map at the sweep's stamp."""

    sweep: Sweep
    T_map_sensor: np.ndarray


class SweepHistory:
    """The last ``capacity_s`` seconds of sweeps, in stamp order.

    A sweep older than the newest one raises ``SweepOrderError``: sweeps of one pass come in stamp order, and a
    time jump (a looping bag) is the pose gate's to announce (``InputAssembler.time_jump``), so two passes of a
    bag never mix.
    """

    def __init__(self, *, capacity_s: float = 2.0) -> None:
        if not capacity_s > 0:
            raise ValueError(f"sweep history capacity must be > 0 s, got {capacity_s}")
        self._capacity_ns = int(capacity_s * NS_PER_S)
        self._stamps: list[int] = []
        self._sweeps: list[PosedSweep] = []

    def __len__(self) -> int:
        return len(self._sweeps)

    def clear(self) -> None:
        self._stamps.clear()
        self._sweeps.clear()

    def add(self, sweep: Sweep, T_map_sensor: np.ndarray) -> None:
        """Append a sweep (stamps must not go backwards) and drop those older than the capacity."""
        if self._stamps and sweep.stamp_ns < self._stamps[-1]:
            raise SweepOrderError(f"sweep at {sweep.stamp_ns} ns is older than the newest one "
                                  f"({self._stamps[-1]} ns)")
        if self._stamps and sweep.stamp_ns == self._stamps[-1]:
            self._sweeps[-1] = PosedSweep(sweep, np.asarray(T_map_sensor, dtype=np.float64))
            return
        self._stamps.append(sweep.stamp_ns)
        self._sweeps.append(PosedSweep(sweep, np.asarray(T_map_sensor, dtype=np.float64)))
        cut = bisect.bisect_left(self._stamps, sweep.stamp_ns - self._capacity_ns)
        if cut:
            del self._stamps[:cut]
            del self._sweeps[:cut]

    def nearest(self, stamp_ns: int, *, slop_ns: int) -> PosedSweep | None:
        """The sweep nearest to ``stamp_ns`` within ``slop_ns`` (the earlier one on a tie), or None."""
        i = bisect.bisect_left(self._stamps, stamp_ns)
        best = None
        for j in (i - 1, i):
            if 0 <= j < len(self._stamps):
                gap = abs(self._stamps[j] - stamp_ns)
                if gap <= slop_ns and (best is None or gap < abs(self._stamps[best] - stamp_ns)):
                    best = j
        return None if best is None else self._sweeps[best]

    def input_frames(self, current: PosedSweep, *, offsets_s: tuple[float, ...], T_map_base: np.ndarray,
                     slop_s: float) -> list[np.ndarray] | None:
        """Points of the sweeps at ``offsets_s`` from ``current`` (oldest first), in the current ego frame.

        Args:
            current: the current sweep (offset 0 takes it directly, without a nearest-sweep lookup).
            offsets_s: e.g. (-1.0, -0.5, 0.0).
            T_map_base: (4, 4) ego pose at the current sweep's stamp.
            slop_s: the largest accepted gap between an offset's time and the sweep used for it.

        Returns:
            One (N_t, 4) float32 array per offset, or None if a sweep is missing (a gap in the data).
        """
        T_base_map = invert_se3(T_map_base)
        frames = []
        for offset in offsets_s:
            posed = current if offset == 0 else self.nearest(
                current.sweep.stamp_ns + int(round(offset * NS_PER_S)), slop_ns=int(slop_s * NS_PER_S))
            if posed is None:
                return None
            frames.append(transform_points(T_base_map @ posed.T_map_sensor, posed.sweep.points).astype(np.float32))
        return frames


class InputAssembler:
    """Posed sweeps -> the model's input frames for each sweep.

    Transforms reach ``poses`` through a pose gate (``core.pose_gate.PoseGate``), which holds each sweep until its
    pose is known and owns the time-jump reset: at a jump it clears the poses and calls ``time_jump`` here, which
    clears the sweep history, so frames of two passes are never mixed.
    """

    def __init__(self, *, offsets_s: tuple[float, ...], map_frame: str, base_frame: str, slop_s: float,
                 history_s: float = 10.0) -> None:
        if not offsets_s or offsets_s[-1] != 0:
            raise ValueError(f"input offsets must end with the current sweep (0 s), got {offsets_s}")
        self.offsets_s = tuple(offsets_s)
        self.map_frame = map_frame
        self.base_frame = base_frame
        self.slop_s = slop_s
        self.poses = PoseBuffer(history_s=history_s)
        self.history = SweepHistory(capacity_s=-min(offsets_s) + 2 * slop_s + 0.5)

    def time_jump(self) -> None:
        """A time jump (the pose gate's listener): forget the sweeps of the old pass."""
        self.history.clear()

    def add_sweep(self, sweep: Sweep) -> PosedSweep:
        """Pose the sweep and keep it.

        Raises:
            TransformLookupError: its pose is not known.
            SweepOrderError: it is older than the newest sweep kept.
        """
        T_map_sensor = self.poses.lookup(self.map_frame, sweep.frame_id, sweep.stamp_ns)
        self.history.add(sweep, T_map_sensor)
        return self.history.nearest(sweep.stamp_ns, slop_ns=0)

    def frames(self, posed: PosedSweep) -> list[np.ndarray] | None:
        """Input frames of a kept sweep, oldest first, in base_link at its stamp; None while history is short."""
        T_map_base = self.poses.lookup(self.map_frame, self.base_frame, posed.sweep.stamp_ns)
        return self.history.input_frames(posed, offsets_s=self.offsets_s, T_map_base=T_map_base, slop_s=self.slop_s)
