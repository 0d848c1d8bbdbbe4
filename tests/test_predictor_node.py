"""The predictor node in a real rclpy graph: it publishes what offline inference predicts for the same sweep,
hot-reloads a newer checkpoint, and drops bad input without going down."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from ros_rig import lidar_and_tf_publishers, reliable_qos

from selfsup_motion_msgs.msg import BevFlowGrid
from selfsup_motion_ros.adapters.bev_motion import flow_grid_to_bev_motion
from selfsup_motion_ros.adapters.msg_types import rclpy_message_types
from selfsup_motion_ros.adapters.pointcloud2 import array_to_pointcloud2
from selfsup_motion_ros.adapters.transforms import transforms_to_tf_message
from selfsup_motion_ros.config import load_config
from selfsup_motion_ros.core.config import to_dict
from selfsup_motion_ros.core.geometry import se3
from selfsup_motion_ros.core.pose_buffer import StampedTransform
from selfsup_motion_ros.core.sweep_history import InputAssembler
from selfsup_motion_ros.core.types import Sweep
from selfsup_motion_ros.inference import MotionPredictor, path_name
from selfsup_motion_ros.model.builder import build_model
from selfsup_motion_ros.nodes.predictor import PredictorNode, rate_limit_hz
from selfsup_motion_ros.training.checkpoint import save_checkpoint

# Real rclpy graphs whose timing depends on the load of the (2-core) machine: a run that misses a deadline is
# retried, a real failure fails every try.
pytestmark = pytest.mark.flaky(reruns=2)

S = 1_000_000_000
T0 = 1_700_000_000 * S
SMALL = {"grid": {"x_range": [-8.0, 8.0], "y_range": [-8.0, 8.0]}, "model": {"width_mult": 0.125}}
TRANSPORT_BENCH = Path(__file__).resolve().parents[1] / "bench" / "bench_sensor_transport.py"
LIDAR_ON_BASE = se3(translation=[0.0, 0.0, 1.8])


def _save(directory, seed: int, *, scale: float = 1.0):
    torch.manual_seed(seed)
    config = load_config(overrides=SMALL)
    model = build_model(config.model, config.grid)
    state = {k: v * scale if v.is_floating_point() else v for k, v in model.state_dict().items()}
    return save_checkpoint(directory, model_state=state, config=to_dict(config), step=seed)


def _sweep(i: int) -> Sweep:
    rng = np.random.default_rng(i)
    pts = np.c_[rng.uniform(-7.5, 7.5, (2000, 2)), rng.uniform(-3.0, -0.5, (2000, 1)), rng.random((2000, 1))]
    return Sweep(stamp_ns=T0 + i * S // 20, frame_id="lidar_top", points=pts.astype(np.float32))


def _ego(i: int) -> StampedTransform:
    return StampedTransform("map", "base_link", T0 + i * S // 20, se3(translation=[0.4 * i, 0.0, 0.0]))


class _Rig:
    """A talker for the predictor's inputs and a listener for its BevFlowGrid output."""

    def __init__(self, context, predictor):
        self.types = rclpy_message_types()
        self.node = Node("predictor_test_rig", context=context)
        self.lidar, self.tf, self.tf_static = lidar_and_tf_publishers(self.node, depth=50)
        self.outputs = []
        self.node.create_subscription(BevFlowGrid, "/motion/bev_flow", self.outputs.append, reliable_qos(50))
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.executor.add_node(predictor)
        self.spin_until(lambda: self.lidar.get_subscription_count() > 0 and self.tf.get_subscription_count() > 0)

    def spin_until(self, predicate, timeout_s: float = 20.0) -> bool:
        deadline = time.monotonic() + timeout_s
        while not predicate() and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.02)
        return predicate()

    def send(self, i: int, sweep: Sweep | None = None) -> None:
        self.tf.publish(transforms_to_tf_message([_ego(i)], types=self.types))
        sweep = sweep or _sweep(i)
        self.lidar.publish(array_to_pointcloud2(sweep.points, stamp_ns=sweep.stamp_ns, frame_id="lidar_top",
                                                types=self.types))

    def drive(self, sweeps: int = 60) -> None:
        """The LiDAR mount on /tf_static, then ``sweeps`` posed sweeps at 20 Hz, spinning briefly between them."""
        self.tf_static.publish(transforms_to_tf_message(
            [StampedTransform("base_link", "lidar_top", 0, LIDAR_ON_BASE)], types=self.types))
        for i in range(sweeps):
            self.send(i)
            self.spin_until(lambda: False, timeout_s=0.03)

    def close(self, predictor) -> None:
        self.executor.shutdown()
        predictor.destroy_node()
        self.node.destroy_node()


@pytest.fixture
def rig_and_predictor(ros_context, tmp_path):
    checkpoints = tmp_path / "checkpoints"
    _save(checkpoints, seed=1)
    predictor = PredictorNode(context=ros_context, checkpoint=str(checkpoints), reload_period_s=0.2)
    rig = _Rig(ros_context, predictor)
    rig.tf_static.publish(transforms_to_tf_message([StampedTransform("base_link", "lidar_top", 0, LIDAR_ON_BASE)],
                                                   types=rig.types))
    yield rig, predictor, checkpoints
    rig.close(predictor)


def test_published_motion_equals_offline_inference(rig_and_predictor):
    rig, predictor, checkpoints = rig_and_predictor
    # 3 s of sweeps at 20 Hz: the -1.0 s input needs 1 s of history, and where /tf lags on a loaded machine the worker
    # supersedes or cannot pose a few (1.2 s of them left it short in some runs)
    for i in range(60):
        rig.send(i)
        rig.spin_until(lambda: False, timeout_s=0.03)
    assert rig.spin_until(lambda: len(rig.outputs) > 0), f"no output; health: {predictor.health().values}"
    rig.spin_until(lambda: False, timeout_s=0.5)
    published = flow_grid_to_bev_motion(rig.outputs[-1])
    assert published.frame_id == "base_link"

    # Offline: the same sweeps and poses through the same assembly and inference path.
    assembler = InputAssembler(offsets_s=(-1.0, -0.5, 0.0), map_frame="map", base_frame="base_link", slop_s=0.03)
    assembler.poses.add_transforms([StampedTransform("base_link", "lidar_top", 0, LIDAR_ON_BASE)], static=True)
    target = (published.stamp_ns - T0) * 20 // S
    for i in range(target + 1):
        assembler.poses.add_transforms([_ego(i)])
        posed = assembler.add_sweep(_sweep(i))
    offline = MotionPredictor.from_checkpoint(checkpoints).predict(assembler.frames(posed),
                                                                  stamp_ns=published.stamp_ns, frame_id="base_link")
    assert np.abs(published.displacement - offline.displacement).max() <= 1e-4
    np.testing.assert_array_equal(published.valid, offline.valid)
    assert published.checkpoint_id == offline.checkpoint_id


def test_a_best_effort_lidar_driver_is_heard_with_at_most_one_sweep_lost(rig_and_predictor):
    """A driver in its own process (so the sweeps cross the DDS transport, not Fast DDS's intra-process path)
    publishes best effort (SensorDataQoS) real-size sweeps (35k points, 0.56 MB) at 20 Hz: the default subscription
    hears it, and the sensor transport (config/fastdds/sensor_transport.xml, which the nodes' mains and the launcher
    set) loses at most one of 40 where the test's own process is busy; Fast DDS's defaults lose a quarter to two
    fifths (bench/bench_sensor_transport.py)."""
    rig, predictor, _ = rig_and_predictor
    from selfsup_motion_ros.ros_env import workspace_environment

    driver = subprocess.Popen([sys.executable, str(TRANSPORT_BENCH), "--role", "publish", "--seconds", "2",
                               "--points", "35000", "--cameras", "0"], stdout=subprocess.PIPE, text=True,
                              env=workspace_environment(dict(os.environ)))  # the driver gets the profile too
    try:
        rig.spin_until(lambda: driver.poll() is not None, timeout_s=60.0)
        rig.spin_until(lambda: False, timeout_s=0.5)
    finally:
        driver.kill()
        out, _ = driver.communicate()
    sent = json.loads(out.strip().splitlines()[-1])["sent"]
    lost = sent - predictor.counts["sweeps"]
    # Fast DDS's defaults lose a quarter to two fifths (docs/benchmarks.md); one lost when the subscriber's process
    # is busy (its worker holds the GIL while the rig's executor spins) is best effort doing what it says
    assert sent == 40 and lost <= 1, f"{lost} of {sent} best-effort sweeps lost (rejects: {predictor.rejects.counts})"


def test_hot_reload_and_bad_input(rig_and_predictor):
    rig, predictor, checkpoints = rig_and_predictor
    first = predictor.health().values["model_version"]
    _save(checkpoints, seed=2)
    assert rig.spin_until(lambda: predictor.health().values["model_version"] != first, timeout_s=10.0)
    assert predictor.health().values["model_version"].startswith("motionnet-v000002")

    bad = array_to_pointcloud2(_sweep(0).points, stamp_ns=T0, frame_id="lidar_top", types=rig.types)
    bad.data = bad.data[:-5]  # length no longer width * point_step
    rig.lidar.publish(bad)
    empty = Sweep(stamp_ns=T0 + S, frame_id="lidar_top", points=np.zeros((0, 4), np.float32))
    rig.send(20, empty)
    assert rig.spin_until(lambda: {"malformed_pointcloud2", "empty_sweep"} <= set(predictor.rejects.counts))
    # still alive: it predicts on good input afterwards, with the new model (stamps after the empty sweep's: sweeps
    # and /tf from before it would be a jump back in time, which starts the 1 s history again). 3 s of sweeps: on a
    # loaded machine /tf lags the sweeps by up to half a second and the worker supersedes some, and 1.2 s of them
    # (as before) left the 1 s history short in a few runs out of ten
    for i in range(21, 81):
        rig.send(i)
        rig.spin_until(lambda: False, timeout_s=0.03)
    assert rig.spin_until(lambda: any(m.checkpoint_id.startswith("motionnet-v000002") for m in rig.outputs))


def test_a_checkpoint_that_predicts_non_finite_motion_is_not_served(rig_and_predictor):
    """Finite weights can still overflow (a diverged fine-tune): the warm-up prediction shows it, the model in
    service stays."""
    rig, predictor, checkpoints = rig_and_predictor
    first = predictor.health().values["model_version"]
    _save(checkpoints, seed=3, scale=1e30)
    assert rig.spin_until(lambda: "checkpoint_refused" in predictor.rejects.counts, timeout_s=10.0), \
        predictor.health().values
    assert predictor.health().values["model_version"] == first
    _save(checkpoints, seed=4)  # the next good one is served
    assert rig.spin_until(lambda: predictor.health().values["model_version"].startswith("motionnet-v000003"),
                          timeout_s=10.0)


def test_sweeps_without_predictions_turn_health_to_error_and_back(ros_context, tmp_path):
    """The watchdog over DDS: sweeps whose /tf never comes produce nothing; after stall_s the node says ERROR (its
    thread is alive, so only the watchdog can tell), and predictions make it healthy again."""
    from selfsup_motion_ros.core.health import ERROR, WARN

    checkpoints = tmp_path / "checkpoints"
    _save(checkpoints, seed=1)
    predictor = PredictorNode(context=ros_context, checkpoint=str(checkpoints), stall_s=1.0)
    rig = _Rig(ros_context, predictor)
    try:
        rig.tf_static.publish(transforms_to_tf_message(
            [StampedTransform("base_link", "lidar_top", 0, LIDAR_ON_BASE)], types=rig.types))
        for i in range(3):  # sweeps only, no /tf: nothing can be posed
            sweep = _sweep(i)
            rig.lidar.publish(array_to_pointcloud2(sweep.points, stamp_ns=sweep.stamp_ns, frame_id="lidar_top",
                                                   types=rig.types))
        assert rig.spin_until(lambda: predictor.counts["sweeps"] == 3, timeout_s=10.0)
        assert rig.spin_until(lambda: predictor.health().level == ERROR, timeout_s=10.0)
        health = predictor.health()
        assert predictor.worker.alive and health.message.startswith("worker produced nothing for")
        for i in range(3, 70):
            rig.send(i)
            rig.spin_until(lambda: False, timeout_s=0.03)
        # Healthy again: WARN only for the unposed sweeps it counted, no longer ERROR.
        assert rig.spin_until(lambda: rig.outputs and predictor.health().level == WARN, timeout_s=20.0), \
            predictor.health()
        # the three unposed sweeps at least: where /tf lags on a loaded machine, a few more wait past the gate
        assert predictor.health().message == "rejected inputs" and predictor.rejects.counts["pose_missing"] >= 3
    finally:
        rig.close(predictor)


def test_a_sweep_older_than_the_newest_does_not_break_the_worker(rig_and_predictor):
    """Over DDS: a sweep from 0.5 s back while /tf still covers it (a re-sent or reordered sweep), then a 5 s jump
    back with the sweep before its /tf. Neither may raise in the worker; predictions go on after both."""
    rig, predictor, _ = rig_and_predictor
    rig.drive()
    assert rig.spin_until(lambda: len(rig.outputs) > 0)
    rig.send(50)  # older than the newest (59), its pose is in the buffer
    rig.spin_until(lambda: False, timeout_s=0.3)
    def earlier(i: int) -> Sweep:  # sweep i of a pass 5 s earlier
        return Sweep(stamp_ns=T0 + (i - 100) * S // 20, frame_id="lidar_top", points=_sweep(i).points)

    for i in range(24):  # 5 s back in time: each sweep first, its /tf after
        sweep = earlier(i)
        rig.lidar.publish(array_to_pointcloud2(sweep.points, stamp_ns=sweep.stamp_ns, frame_id="lidar_top",
                                               types=rig.types))
        rig.spin_until(lambda: False, timeout_s=0.01)
        rig.tf.publish(transforms_to_tf_message([_ego(i - 100)], types=rig.types))
        rig.spin_until(lambda: False, timeout_s=0.03)
    before = len(rig.outputs)
    # 3 s more of the new pass: where /tf lags the sweeps by half a second (a loaded machine), the sweeps that wait
    # for it beyond the gate's capacity go unposed and the 1 s history starts again after them
    for i in range(24, 84):
        rig.tf.publish(transforms_to_tf_message([_ego(i - 100)], types=rig.types))
        rig.lidar.publish(array_to_pointcloud2(earlier(i).points, stamp_ns=earlier(i).stamp_ns, frame_id="lidar_top",
                                               types=rig.types))
        rig.spin_until(lambda: False, timeout_s=0.03)
    assert rig.spin_until(lambda: len(rig.outputs) > before, timeout_s=20.0)
    values = predictor.health().values
    assert predictor.worker.alive and not any(k.startswith("worker_errors.") for k in values), values


def test_rate_limit_follows_the_measured_compute_time():
    # 50 ms per prediction, half a core: 10 Hz; capped by max_rate_hz; nothing measured yet: the cap alone.
    assert rate_limit_hz(max_rate_hz=0.0, cpu_share=0.5, compute_s=0.05) == pytest.approx(10.0)
    assert rate_limit_hz(max_rate_hz=4.0, cpu_share=0.5, compute_s=0.05) == 4.0
    assert rate_limit_hz(max_rate_hz=4.0, cpu_share=0.5, compute_s=float("nan")) == 4.0
    assert rate_limit_hz(max_rate_hz=0.0, cpu_share=0.0, compute_s=0.2) == 0.0
    assert rate_limit_hz(max_rate_hz=20.0, cpu_share=0.6, compute_s=0.2) == pytest.approx(3.0)


def test_max_rate_skips_sweeps_and_counts_them(ros_context, tmp_path):
    # Sweeps every ~30 ms of wall time under a 2 Hz cap: at most the bucket's 2 at once plus 2 per second pass.
    checkpoints = tmp_path / "checkpoints"
    _save(checkpoints, seed=1)
    predictor = PredictorNode(context=ros_context, checkpoint=str(checkpoints), max_rate_hz=2.0)
    rig = _Rig(ros_context, predictor)
    try:
        started = time.monotonic()
        rig.drive(sweeps=40)
        assert rig.spin_until(lambda: predictor.counts["predictions"] > 0), predictor.health().values
        elapsed = time.monotonic() - started
        values = predictor.health().values
        assert int(values["rate_limited"]) > 0, values
        assert int(values["predictions"]) <= 2 + 2.0 * elapsed + 1, (values, elapsed)
    finally:
        rig.close(predictor)


def test_runtime_auto_is_measured_on_the_first_real_input_and_shown_in_diagnostics(ros_context, tmp_path):
    checkpoints = tmp_path / "checkpoints"
    _save(checkpoints, seed=1)
    predictor = PredictorNode(context=ros_context, checkpoint=str(checkpoints), runtime="auto")
    rig = _Rig(ros_context, predictor)
    try:
        before = predictor.health().values
        assert before["runtime"] == "torch" and not any(k.startswith("runtime_measured_ms.") for k in before)
        rig.drive()
        assert rig.spin_until(lambda: len(rig.outputs) > 0), f"no output; health: {predictor.health().values}"
        values = predictor.health().values
        measured = {k.split(".", 1)[1]: float(v) for k, v in values.items() if k.startswith("runtime_measured_ms.")}
        assert set(measured) == {"torch", "torch_channels_last", "onnxruntime"}
        fastest = min(measured, key=measured.get)
        assert (values["runtime"], values["channels_last"]) == (fastest.split("_")[0],
                                                                str(fastest.endswith("channels_last")).lower())
        assert path_name(predictor._predictor.settings) == fastest  # the path timed fastest serves
    finally:
        rig.close(predictor)


def test_int8_serves_fp32_until_calibrated_on_the_first_real_sweeps(ros_context, tmp_path):
    checkpoints = tmp_path / "checkpoints"
    _save(checkpoints, seed=1)
    predictor = PredictorNode(context=ros_context, checkpoint=str(checkpoints), runtime="auto", precision="int8",
                              calibration_sweeps=2)
    rig = _Rig(ros_context, predictor)
    try:
        before = predictor.health().values
        assert before["runtime"] == "onnxruntime" and before["precision"] == "fp32"
        rig.drive()
        assert rig.spin_until(lambda: len(rig.outputs) > 0), f"no output; health: {predictor.health().values}"
        assert rig.spin_until(lambda: predictor.health().values["precision"] == "int8"), predictor.health().values
        assert len(predictor._calibration) == 2
        assert not any(k.startswith("runtime_measured_ms.") for k in predictor.health().values)  # nothing to choose
    finally:
        rig.close(predictor)
