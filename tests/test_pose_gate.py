"""PoseGate: sensor data released in arrival order once /tf covers it, after waiting too long, past its capacity,
and around a time jump."""

from __future__ import annotations

import numpy as np
import pytest

from selfsup_motion_ros.core.pose_buffer import PoseBuffer, StampedTransform
from selfsup_motion_ros.core.pose_gate import PoseGate

S = 1_000_000_000


def _pose(stamp_ns: int, x: float = 0.0) -> list[StampedTransform]:
    T = np.eye(4)
    T[0, 3] = x
    return [StampedTransform("map", "base_link", stamp_ns, T)]


def _gate(**kwargs) -> tuple[PoseGate, list]:
    released: list = []
    gate = PoseGate(PoseBuffer(), target_frame="map", source_frame="base_link",
                    release=lambda kind, item: released.append((kind, item)), **kwargs)
    return gate, released


def test_items_wait_until_tf_covers_their_stamp_and_keep_their_order():
    gate, released = _gate()
    gate.add("sweep", "s1", 1 * S)
    gate.add("calibration", "c", None)  # no stamp: stays behind s1
    gate.add("frame", "f2", 2 * S)
    gate.release()
    assert released == [] and len(gate) == 3  # no /tf yet
    gate.add_transforms(_pose(0))
    gate.add_transforms(_pose(int(1.5 * S)))
    gate.release()
    assert released == [("sweep", "s1"), ("calibration", "c")] and len(gate) == 1
    gate.add_transforms(_pose(2 * S))
    gate.release()
    assert released[-1] == ("frame", "f2") and len(gate) == 0 and gate.expired == 0


def test_an_item_with_a_sensor_frame_waits_for_the_whole_chain_like_tf2():
    """/tf covers the sweep's stamp, but base_link -> lidar_top (/tf_static) is not there yet: the sweep waits for
    it; an item without a frame is posed by the map -> base_link edge alone."""
    gate, released = _gate()
    gate.add("sweep", "s1", 1 * S, frame_id="lidar_top")
    gate.add_transforms(_pose(0))
    gate.add_transforms(_pose(2 * S))
    gate.release()
    assert released == [] and len(gate) == 1
    gate.add_transforms([StampedTransform("base_link", "lidar_top", 0, np.eye(4))], static=True)
    gate.release()
    assert released == [("sweep", "s1")] and gate.expired == 0


def test_unstamped_item_goes_straight_through_when_nothing_waits():
    gate, released = _gate()
    gate.add("calibration", "c", None)
    assert released == [("calibration", "c")]


def test_item_without_its_pose_is_released_after_wait_s_of_newer_data_and_counted():
    gate, released = _gate(wait_s=1.0)
    gate.add_transforms(_pose(0))
    gate.add("sweep", "s1", int(0.5 * S))
    gate.add("sweep", "s2", int(1.4 * S))
    gate.release()
    assert released == []  # s1 has waited 0.9 s of data time
    gate.add("sweep", "s3", int(1.6 * S))
    gate.release()
    assert released == [("sweep", "s1")] and gate.expired == 1 and len(gate) == 2


def test_capacity_bounds_what_waits():
    gate, released = _gate(capacity=2)
    for k in range(4):
        gate.add("sweep", k, S)  # time stands still: only the capacity releases
    gate.release()
    assert [item for _, item in released] == [0, 1] and len(gate) == 2 and gate.expired == 2


def test_time_jump_releases_what_is_held_then_restarts_the_poses():
    gate, released = _gate()
    gate.add_transforms(_pose(10 * S))
    gate.add("sweep", "late", 11 * S)  # beyond /tf when the jump comes
    gate.add_transforms(_pose(1 * S, x=5.0))  # the bag loops
    assert released == [("sweep", "late")] and gate.time_jumps == 1
    assert gate.poses.time_range("map", "base_link") == (S, S)
    assert gate.poses.lookup("map", "base_link", S)[0, 3] == pytest.approx(5.0)


def test_time_jump_hook_runs_while_the_old_poses_are_still_there():
    seen = []
    released = []
    gate = PoseGate(PoseBuffer(), target_frame="map", source_frame="base_link",
                    release=lambda kind, item: released.append(item),
                    on_time_jump=lambda: seen.append((list(released), gate.poses.time_range("map", "base_link"))))
    gate.add_transforms(_pose(10 * S))
    gate.add("sweep", "late", 11 * S)
    gate.add_transforms(_pose(1 * S))  # the bag loops
    assert seen == [(["late"], (10 * S, 10 * S))]  # after the release, before the old poses go
    assert gate.poses.time_range("map", "base_link") == (S, S)


def test_bad_arguments_show_the_value():
    with pytest.raises(ValueError, match="wait_s must be > 0, got 0"):
        _gate(wait_s=0)
    with pytest.raises(ValueError, match="capacity must be >= 1, got 0"):
        _gate(capacity=0)


def test_sensor_data_that_jumps_before_tf_waits_for_the_new_pass_poses():
    """A looping bag whose first new sweep comes before the first new /tf: the old pass's poses (which reach past the
    new stamps) must not pose it; it waits for the new pass's /tf, and the consumer hears of the jump once."""
    jumps = []
    released = []
    gate = PoseGate(PoseBuffer(), target_frame="map", source_frame="base_link",
                    release=lambda kind, item: released.append((item, gate.poses.lookup("map", "base_link", S)[0, 3]
                                                                if item.startswith("new") else None)),
                    on_time_jump=lambda: jumps.append(list(released)))
    gate.add_transforms(_pose(1 * S))
    gate.add_transforms(_pose(10 * S))
    gate.add("sweep", "old", 10 * S)
    gate.release()
    gate.add("sweep", "new", 1 * S)  # the loop starts on the LiDAR topic: /tf still says 10 s
    gate.release()
    assert [item for item, _ in released] == ["old"] and jumps == [[("old", None)]] and len(gate) == 1
    gate.add_transforms(_pose(10 * S + S // 2))  # a straggler of the old pass: still waiting
    gate.release()
    assert len(gate) == 1
    gate.add_transforms(_pose(1 * S, x=5.0))  # now /tf loops too
    assert released[-1] == ("new", pytest.approx(5.0)) and len(jumps) == 1 and gate.time_jumps == 1


def test_a_jump_seen_on_tf_first_is_not_counted_again_when_the_sensor_data_follows():
    gate, released = _gate()
    gate.add_transforms(_pose(10 * S))
    gate.add("sweep", "old", 10 * S)
    gate.add_transforms(_pose(1 * S, x=5.0))  # /tf loops first
    gate.add("sweep", "new", 1 * S)
    gate.release()
    assert [item for _, item in released] == ["old", "new"] and gate.time_jumps == 1
