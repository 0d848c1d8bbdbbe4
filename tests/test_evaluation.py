"""Ground-truth samples of a bag for the evaluation: what is passed over is counted."""

from __future__ import annotations

from collections import Counter

from selfsup_motion_ros.core.config import load_config
from selfsup_motion_ros.evaluation import gt_samples


def test_ground_truth_samples_count_the_sweeps_they_pass_over(synthetic_bag):
    skipped: Counter[str] = Counter()
    config = load_config(overrides={"grid": {"x_range": [-16.0, 16.0], "y_range": [-16.0, 16.0], "cell_size": 0.5}})
    samples = list(gt_samples(str(synthetic_bag), config, progress=False, skipped=skipped))
    # A 3 s scene, a sample every 0.5 s: the first second lacks input history, the last one boxes 1 s ahead.
    assert samples and skipped["short_history"] >= 1 and skipped["no_pose_or_horizon_boxes"] >= 1, skipped
    assert set(skipped) <= {"no_boxes_at_stamp", "no_pose_or_horizon_boxes", "short_history"}
