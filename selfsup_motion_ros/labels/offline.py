"""Offline labelling of one bag: its messages in recorded order through the same window builder and sweep labeller
as the online labeler node. ``label_bag`` is the service the ``label`` and ``dataset`` commands call."""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from selfsup_motion_ros.config import Config
from selfsup_motion_ros.core.pose_buffer import PoseBuffer
from selfsup_motion_ros.core.types import BoxSet, CameraCalibration, CameraFrame, Sweep
from selfsup_motion_ros.data.bag import BagReader
from selfsup_motion_ros.labels.builder import PreparedSweep, WindowBuilder
from selfsup_motion_ros.labels.pipeline import SweepLabeler
from selfsup_motion_ros.labels.window import LabelledWindow

log = logging.getLogger(__name__)


@dataclass
class BagLabelling:
    """What labelling a bag did: the builder (its stats), the labeller (its timer), the cameras found and the
    configured cameras the bag lacks."""

    builder: WindowBuilder
    labeler: SweepLabeler
    cameras: tuple[str, ...]
    missing_cameras: tuple[str, ...]
    windows: int = 0


def label_bag(bag: str | Path, config: Config, *, on_sweep_labelled: Callable[[PreparedSweep], None] | None = None,
              on_boxes: Callable[[BoxSet], None] | None = None, progress: bool = True,
              max_windows: int | None = None, result: BagLabelling | None = None) -> Iterator[LabelledWindow]:
    """Yield the labelled windows of ``bag`` in stamp order.

    Args:
        bag: ROS 2 bag (directory, .mcap or .db3) of the topic contract in ``config.topics``.
        on_sweep_labelled: called with every labelled sweep (quality reports, pictures).
        on_boxes: called with every ground-truth box set of the bag (simulated or converted bags).
        max_windows: stop after this many windows.
        result: filled with the builder, labeller and camera lists as labelling goes (read it after the loop).
    """
    topics = config.topics.in_root()  # as the bag names them
    poses = PoseBuffer()
    labeler = SweepLabeler(config.labels, config.grid)
    with BagReader(bag, topics=topics) as reader:
        present = set(reader.summary())
        cameras = tuple(c.name for c in topics.cameras if c.image_topic in present)
        missing = tuple(c.name for c in topics.cameras if c.image_topic not in present)
        if not cameras:
            log.warning("bag %s has none of the configured camera topics; every point is unseen", bag)
        elif missing:
            log.warning("bag %s lacks the configured cameras %s; labelling with %s", bag, list(missing),
                        list(cameras))
        builder = WindowBuilder(config=config.labels, grid=config.grid, poses=poses, labeler=labeler,
                                cameras=cameras, map_frame=topics.map_frame, base_frame=topics.base_frame,
                                on_sweep_labelled=on_sweep_labelled)
        state = result if result is not None else BagLabelling(builder, labeler, cameras, missing)
        state.builder, state.labeler, state.cameras, state.missing_cameras = builder, labeler, cameras, missing
        bar = tqdm(reader.messages(), total=reader.message_count, unit="msg", desc=f"label {Path(bag).name}",
                   disable=not progress, dynamic_ncols=True)
        gate = builder.pose_gate(poses)  # the labeler node's: /tf may be written after the data it poses
        for message in bar:
            data = message.data
            if isinstance(data, Sweep):
                gate.add("sweep", data, data.stamp_ns, frame_id=data.frame_id)
            elif isinstance(data, CameraFrame):
                gate.add("frame", data, data.stamp_ns, frame_id=data.frame_id)
            elif isinstance(data, CameraCalibration):
                gate.add("calibration", data, None)
            elif isinstance(data, BoxSet):
                if on_boxes is not None:
                    on_boxes(data)
            elif isinstance(data, list):
                gate.add_transforms(data, static=message.topic == topics.tf_static)
            gate.release()
            for window in builder.process():
                state.windows += 1
                yield window
                if max_windows is not None and state.windows >= max_windows:
                    bar.close()
                    return
            bar.set_postfix(windows=state.windows, skipped=builder.stats.skipped(), refresh=False)
        bar.close()
        gate.release(force=True)  # the bag's end: no more /tf will come
        for window in builder.finish():
            state.windows += 1
            yield window
            if max_windows is not None and state.windows >= max_windows:
                return
