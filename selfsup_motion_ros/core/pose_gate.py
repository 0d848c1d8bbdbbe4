"""Sensor data that waits for its pose, like a tf2 message filter.

Live /tf arrives on its own subscription (and at ~90 Hz often behind the sweeps and images it poses), so a consumer
that needs the ego pose at a sensor stamp must hold that data until the pose buffer reaches the stamp. ``PoseGate``
holds stamped items in arrival order and releases them, still in order, once the buffer covers their stamp, or once
``wait_s`` of newer data went by without it (counted; the consumer then finds no pose and deals with that), or when
more than ``capacity`` wait (time that stops must not grow the queue). An item that names its sensor frame waits,
as in tf2, until the whole chain to the target frame is known at its stamp (/tf_static may come after the first
/tf); one that does not waits for the target -> source edge alone.

Items without a stamp (calibrations, say) keep their place behind the items held before them. A time jump (a
looping bag) is seen on whichever stream brings it first. On /tf: everything held is released (its poses are still
in the buffer), ``on_time_jump`` runs while the old poses are still there (a consumer that looks poses up later
finishes its work of the old pass), then the buffer restarts. On the sensor data (an item more than ``wait_s``
older than the newest; /tf comes on its own subscription and may be a message behind): the items of the old pass
are released and ``on_time_jump`` runs the same way, but the new pass's items wait for the new pass's /tf, which
the old poses must not stand in for.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterable
from typing import Any

from selfsup_motion_ros.core.checks import require
from selfsup_motion_ros.core.pose_buffer import PoseBuffer, StampedTransform, TimeJumpError, TransformLookupError
from selfsup_motion_ros.core.types import NS_PER_S



class PoseGate:
    """Holds (kind, item, stamp) until ``poses`` covers ``target_frame -> source_frame`` at the stamp.

    Args:
        poses: the pose buffer the consumer looks poses up in; the gate feeds it the transforms.
        target_frame, source_frame: the edge that must cover a stamp (e.g. ``map`` -> ``base_link``).
        release: called with (kind, item) for every released item, in arrival order.
        wait_s: data time an item waits for its pose before it is released without one [s].
        capacity: most items held; beyond it the oldest is released.
        on_time_jump: called after a time jump's release and before the poses of the old pass are cleared.
    """

    def __init__(self, poses: PoseBuffer, *, target_frame: str, source_frame: str,
                 release: Callable[[str, Any], None], wait_s: float = 1.0, capacity: int = 1000,
                 on_time_jump: Callable[[], None] | None = None) -> None:
        require("", "> 0", wait_s=wait_s)
        require("", ">= 1", capacity=capacity)
        self.poses = poses
        self.target_frame, self.source_frame = target_frame, source_frame
        self._release_item = release
        self._on_time_jump = on_time_jump
        self._wait_ns = int(wait_s * NS_PER_S)
        self.capacity = capacity
        self._held: deque[tuple[str, Any, int, str | None]] = deque()
        self._newest_ns: int | None = None
        self.expired = 0  # items released after waiting wait_s (or past capacity) without their pose
        self.time_jumps = 0
        self._awaiting_tf_jump = False  # the sensor data jumped back; /tf has not yet

    def __len__(self) -> int:
        return len(self._held)

    def add(self, kind: str, item: Any, stamp_ns: int | None, *, frame_id: str | None = None) -> None:
        """Hold an item; ``stamp_ns`` None = no stamp of its own: it goes straight through unless items are held,
        then it waits behind them. ``frame_id``: the item's sensor frame, which must be connected to the target
        frame at ``stamp_ns`` before the item is posed."""
        if stamp_ns is None:
            if not self._held:
                self._release_item(kind, item)
                return
            stamp_ns, frame_id = self._held[-1][2], None
        else:
            if self._newest_ns is not None and stamp_ns < self._newest_ns - self._wait_ns and \
                    not self._awaiting_tf_jump:
                self._jump(old_poses_cover_new_items=False)
            self._newest_ns = stamp_ns
        self._held.append((kind, item, stamp_ns, frame_id))

    def _jump(self, *, old_poses_cover_new_items: bool) -> None:
        """A time jump: release what is held (the old pass, with its poses) and tell the consumer."""
        self.time_jumps += 1
        self.release(force=True)
        if self._on_time_jump is not None:
            self._on_time_jump()
        self._awaiting_tf_jump = not old_poses_cover_new_items

    def add_transforms(self, transforms: Iterable[StampedTransform], *, static: bool = False) -> None:
        """Feed /tf (or /tf_static) to the pose buffer; raises ValueError for transforms it rejects."""
        transforms = list(transforms)
        try:
            self.poses.add_transforms(transforms, static=static)
            # /tf that goes on without jumping but reaches the new pass's stamps: the sensor jump was its own (a
            # straggler of the old pass, far ahead of the new stamps, is not that).
            if self._awaiting_tf_jump and not static and \
                    min(t.stamp_ns for t in transforms) <= self._newest_ns + self._wait_ns:
                self._awaiting_tf_jump = False
        except TimeJumpError:
            if self._awaiting_tf_jump:  # the sensor data jumped first: what is held is the new pass
                self._awaiting_tf_jump = False
            else:
                self._jump(old_poses_cover_new_items=True)
                self._newest_ns = None  # the sensor data's own step back, still to come, is this same jump
            self.poses.clear()  # static transforms stay
            self.poses.add_transforms(transforms, static=static)
            self.release()

    def _horizon_ns(self) -> int | None:
        try:
            return self.poses.time_range(self.target_frame, self.source_frame)[1]
        except ValueError:
            return None  # no /tf for the edge yet

    def _connected(self, frame_id: str, stamp_ns: int) -> bool:
        try:
            self.poses.lookup(self.target_frame, frame_id, stamp_ns)
        except TransformLookupError:
            return False
        return True

    def release(self, *, force: bool = False) -> None:
        """Release the held items whose stamp is covered (or that waited too long, or all with ``force``)."""
        horizon = None if self._awaiting_tf_jump else self._horizon_ns()
        while self._held:
            kind, item, stamp, frame_id = self._held[0]
            posed = horizon is not None and stamp <= horizon and \
                (frame_id is None or self._connected(frame_id, stamp))
            expired = (self._newest_ns is not None and abs(self._newest_ns - stamp) > self._wait_ns) or \
                len(self._held) > self.capacity
            if not (force or posed or expired):
                return
            if expired and not posed and not force:
                self.expired += 1
            self._held.popleft()
            self._release_item(kind, item)
