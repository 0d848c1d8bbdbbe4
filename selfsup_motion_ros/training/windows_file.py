"""A bag's labelled windows in a window file (a replay buffer, ``windows.sqlite``) that training reads.

Written under a temporary name and renamed once complete, so an interrupted run leaves nothing that training would
take for a finished window file.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from selfsup_motion_ros.config import Config
from selfsup_motion_ros.core.types import BoxSet
from selfsup_motion_ros.labels.builder import PreparedSweep
from selfsup_motion_ros.labels.offline import BagLabelling, label_bag
from selfsup_motion_ros.labels.window import LabelledWindow
from selfsup_motion_ros.training.replay_buffer import ReplayBuffer

WINDOWS_NAME = "windows.sqlite"


@dataclass(frozen=True)
class WindowsFile:
    """What ``label_bag_to_file`` wrote.

    Attributes:
        path: the window file (None when no window was labelled: then no file is left).
        windows: windows written.
        points / dynamic_points: frame-0 points of all windows, and those labelled dynamic.
    """

    path: Path | None
    windows: int
    points: int
    dynamic_points: int


def label_bag_to_file(bag: str | Path, config: Config, out_dir: str | Path, *,
                      on_sweep_labelled: Callable[[PreparedSweep], None] | None = None,
                      on_boxes: Callable[[BoxSet], None] | None = None, max_windows: int | None = None,
                      result: BagLabelling | None = None) -> WindowsFile:
    """Pseudo-label ``bag`` with ``config`` into ``out_dir/windows.sqlite`` (scene = the bag's name); the callbacks
    and ``result`` are ``labels.offline.label_bag``'s."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    target, partial = out / WINDOWS_NAME, out / f".{WINDOWS_NAME}.partial"
    for stale in out.glob(f".{WINDOWS_NAME}.partial*"):
        stale.unlink()
    scene = Path(bag).stem
    buffer = ReplayBuffer(partial, max_windows=config.replay.max_windows, max_bytes=config.replay.max_bytes)
    written = points = dynamic = 0
    try:
        for window in label_bag(bag, config, on_sweep_labelled=on_sweep_labelled, on_boxes=on_boxes,
                                max_windows=max_windows, result=result):
            _store(buffer, window, scene)
            written += 1
            points += len(window.frame_masks[0])
            dynamic += int((window.frame_masks[0] == 1).sum())
    finally:
        buffer.close()
    if written:
        partial.replace(target)
    else:
        partial.unlink(missing_ok=True)
    return WindowsFile(path=target if written else None, windows=written, points=points, dynamic_points=dynamic)


def _store(buffer: ReplayBuffer, window: LabelledWindow, scene: str) -> None:
    buffer.add(window.to_bytes(), stamp_ns=window.stamp_ns, scene=scene, window_id=str(window.stamp_ns),
               info={"points": int(len(window.frame_points[0])), "dynamic": int((window.frame_masks[0] == 1).sum()),
                     "pieces": int(window.pieces.max(initial=-1) + 1)})
