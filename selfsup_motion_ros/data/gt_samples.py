"""Ground-truth samples of a bag: evaluated sweeps with their input frames and the cell motion at each horizon."""

from __future__ import annotations

from collections import Counter, deque
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from selfsup_motion_ros.config import Config
from selfsup_motion_ros.core.geometry import invert_se3
from selfsup_motion_ros.core.pose_buffer import TransformLookupError
from selfsup_motion_ros.core.pose_gate import PoseGate
from selfsup_motion_ros.core.sweep_history import InputAssembler, SweepOrderError
from selfsup_motion_ros.core.types import BoxSet, NS_PER_S, Sweep
from selfsup_motion_ros.data.bag import BagReader
from selfsup_motion_ros.data.gt_motion import boxes_at_horizons, gt_bev_motion, unique_box_sets

GT_HORIZONS_S = (0.5, 1.0, -0.5)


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


def require_ground_truth(reader: BagReader, config: Config) -> str:
    """The ground-truth topic of ``config`` (as the bag names it), from the bag's index; ValueError naming the bag
    and the topic when the bag holds no message on it."""
    topic = config.topics.in_root().ground_truth
    if reader.topic_counts.get(topic, 0) == 0:
        raise ValueError(f"bag {reader.path} has no ground truth on {topic}: evaluation, oracle labels and "
                         f"supervised training need a bag made for it (the simulator's, or converted nuScenes)")
    return topic


def _box_sets(reader: BagReader, config: Config) -> list[BoxSet]:
    topic = require_ground_truth(reader, config)
    return unique_box_sets([m.data for m in reader.messages([topic])])


POSE_LOOKAHEAD_S = 2.0  # a sweep waits for /tf written after it (localisation latency) this long, in bag time


def gt_samples(bag: str | Path, config: Config, *, progress: bool = True,
               skipped: Counter[str] | None = None) -> Iterator[GtSample]:
    """Ground-truth samples of a bag: every ``eval.every_s`` a sweep with boxes at its stamp and at every horizon,
    with the model's input frames for it.

    A sweep waits for its pose in the online nodes' pose gate (``core.pose_gate``): until /tf reaches its stamp,
    however the bag orders the two, or ``POSE_LOOKAHEAD_S`` of later sweeps. Sweeps due for a sample but without
    boxes at their stamp, a pose or boxes at every horizon (a scene's last second), or enough history, and sweeps
    older than one before them, are passed over and counted in ``skipped`` by reason (``no_boxes_at_stamp``,
    ``no_pose_or_horizon_boxes``, ``short_history``, ``out_of_order``)."""
    skipped = Counter() if skipped is None else skipped
    ev, topics = config.eval, config.topics.in_root()
    assembler = InputAssembler(offsets_s=config.model.input_offsets_s, map_frame=topics.map_frame,
                               base_frame=topics.base_frame, slop_s=ev.slop_s)
    tolerance_ns = int(ev.box_tolerance_s * NS_PER_S)
    posed: deque[Sweep] = deque()  # released by the gate, in arrival order
    gate = PoseGate(assembler.poses, target_frame=topics.map_frame, source_frame=topics.base_frame,
                    release=lambda _, sweep: posed.append(sweep), wait_s=POSE_LOOKAHEAD_S,
                    capacity=10_000, on_time_jump=assembler.time_jump)
    with BagReader(bag, topics=topics) as reader:
        box_sets = _box_sets(reader, config)
        box_stamps = np.array([b.stamp_ns for b in box_sets], dtype=np.int64)
        wanted = [t for t in (topics.lidar, topics.tf, topics.tf_static) if t in reader.summary()]
        total = reader.summary()[topics.lidar].count if topics.lidar in reader.summary() else None
        bar = tqdm(total=total, desc=f"ground truth {Path(bag).name}", unit="sweep", disable=not progress)
        next_ns = None

        def sample_of(sweep: Sweep) -> GtSample | None:
            nonlocal next_ns
            if next_ns is not None and sweep.stamp_ns < next_ns:
                return None
            near = int(np.argmin(np.abs(box_stamps - sweep.stamp_ns)))
            if abs(int(box_stamps[near]) - sweep.stamp_ns) > tolerance_ns + ev.slop_s * NS_PER_S:
                skipped["no_boxes_at_stamp"] += 1
                return None
            try:
                frames = assembler.frames(assembler.add_sweep(sweep))
                horizon_boxes = boxes_at_horizons(box_sets, sweep.stamp_ns, GT_HORIZONS_S, tolerance_ns=tolerance_ns)
                T_map_base = assembler.poses.lookup(topics.map_frame, topics.base_frame, sweep.stamp_ns)
            except SweepOrderError:
                skipped["out_of_order"] += 1
                return None
            except (TransformLookupError, ValueError):
                skipped["no_pose_or_horizon_boxes"] += 1  # no pose, or the scene's last second
                return None
            if frames is None:
                skipped["short_history"] += 1
                return None
            gt = gt_bev_motion(frames[-1], box_sets[near], horizon_boxes, invert_se3(T_map_base), config.grid,
                               GT_HORIZONS_S, box_margin=ev.box_margin_m)
            next_ns = sweep.stamp_ns + int(round(ev.every_s * NS_PER_S)) - int(ev.slop_s * NS_PER_S)
            return GtSample(stamp_ns=sweep.stamp_ns, frames=frames, displacement=gt.displacement, valid=gt.valid,
                            non_empty=gt.non_empty, foreground=gt.instance > 0, horizons_s=GT_HORIZONS_S)

        def drained() -> Iterator[GtSample]:
            while posed:
                sample = sample_of(posed.popleft())
                if sample is not None:
                    yield sample

        for msg in reader.messages(wanted):
            if msg.topic == topics.lidar:
                bar.update(1)
                gate.add("sweep", msg.data, msg.data.stamp_ns, frame_id=msg.data.frame_id)
            else:
                gate.add_transforms(msg.data, static=msg.topic == topics.tf_static)
            gate.release()
            yield from drained()
        gate.release(force=True)  # the bag's end: no more /tf will come
        yield from drained()
        bar.close()
