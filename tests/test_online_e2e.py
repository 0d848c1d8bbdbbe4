"""The online system end to end over DDS: a synthetic bag played by the real BagPlayer into the real labeler, trainer
and predictor nodes (one rclpy context, one executor, as `launch` runs them in one process), and what they publish and
write checked."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
import torch
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import OccupancyGrid
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image
from visualization_msgs.msg import MarkerArray

from selfsup_motion_msgs.msg import BevFlowGrid
from selfsup_motion_ros.adapters.bev_motion import flow_grid_to_bev_motion
from selfsup_motion_ros.adapters.diagnostics import diagnostic_array_to_health
from selfsup_motion_ros.config import load_config
from selfsup_motion_ros.core.config import to_dict
from selfsup_motion_ros.core.types import Sweep
from selfsup_motion_ros.data.bag import read_bag
from selfsup_motion_ros.labels.window import LabelledWindow
from selfsup_motion_ros.model.builder import build_model
from selfsup_motion_ros.nodes.labeler import LabelerNode
from selfsup_motion_ros.nodes.player import BagPlayer
from selfsup_motion_ros.nodes.predictor import PredictorNode
from selfsup_motion_ros.nodes.trainer import TrainerNode
from selfsup_motion_ros.training.checkpoint import list_checkpoints, load_checkpoint, save_checkpoint
from selfsup_motion_ros.training.replay_buffer import ReplayBuffer

# Real rclpy graphs whose timing depends on the load of the (2-core) machine: a run that misses a deadline is
# retried, a real failure fails every try.
pytestmark = pytest.mark.flaky(reruns=2)

# The 3 s bag gives two or three windows, too few to hold any back: every checkpoint is served unchecked here (the
# review of candidates has its own tests, test_trainer_node.py and test_promotion.py); the wiring is the same.
SMALL = {"grid": {"x_range": [-16.0, 16.0], "y_range": [-16.0, 16.0]}, "model": {"width_mult": 0.125},
         "labels": {"flow": {"dis_preset": "ultrafast"}}, "promotion": {"enabled": False},
         "train": {"keep_checkpoints": 100}}  # every version the trainer writes stays, for the checks below
NODES = ("selfsup_motion/labeler", "selfsup_motion/trainer", "selfsup_motion/predictor")


class _Listener:
    """Records every output topic of the predictor and every node's /diagnostics."""

    def __init__(self, context) -> None:
        self.node = Node("online_e2e_listener", context=context)
        qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        self.received: dict[str, list] = {}
        for topic, cls in (("/motion/bev_flow", BevFlowGrid), ("/motion/speed", OccupancyGrid),
                           ("/motion/moving", OccupancyGrid), ("/motion/arrows", MarkerArray),
                           ("/motion/flow_image", Image), ("/diagnostics", DiagnosticArray)):
            self.received[topic] = []
            self.node.create_subscription(cls, topic, self.received[topic].append, qos)

    def healths(self) -> dict[str, list]:
        """Node name -> every NodeHealth it published."""
        out: dict[str, list] = {}
        for msg in list(self.received["/diagnostics"]):
            for health in diagnostic_array_to_health(msg)[1]:
                out.setdefault(health.name, []).append(health)
        return out


def _wait(predicate, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while not predicate() and time.monotonic() < deadline:
        time.sleep(0.1)
    return predicate()


@pytest.fixture
def online(ros_context, tmp_path, synthetic_bag):
    """The four nodes and a listener spinning in one executor; yields them, then shuts everything down."""
    config_file = tmp_path / "online.yaml"
    config_file.write_text(yaml.safe_dump(SMALL))
    config = load_config(config_file)
    checkpoints = tmp_path / "checkpoints"
    torch.manual_seed(0)
    save_checkpoint(checkpoints, model_state=build_model(config.model, config.grid).state_dict(),
                    config=to_dict(config), step=0)
    buffer_path = str(tmp_path / "replay.sqlite")
    labeler = LabelerNode(context=ros_context, config_file=str(config_file), buffer_path=buffer_path, scene="seed7",
                          diagnostics_period_s=0.5)
    trainer = TrainerNode(context=ros_context, config_file=str(config_file), buffer_path=buffer_path,
                          checkpoint_dir=str(checkpoints), batch_size=1, min_windows=1, checkpoint_period_s=1.0,
                          diagnostics_period_s=0.5)
    predictor = PredictorNode(context=ros_context, config_file=str(config_file),
                              checkpoint=str(checkpoints / "serving"),
                              reload_period_s=0.5, diagnostics_period_s=0.5)
    # Quarter speed: the 3 s bag then leaves the predictor (and /tf, which its sweeps wait for) time for several
    # predictions while labeler and trainer share the process on a loaded 2-core machine.
    player = BagPlayer(synthetic_bag, rate=0.25, context=ros_context)
    listener = _Listener(ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    alive = [labeler, trainer, predictor, player, listener.node]

    def stop(node) -> None:
        executor.remove_node(node)
        alive.remove(node)
        node.destroy_node()

    nodes = {"labeler": labeler, "trainer": trainer, "predictor": predictor, "player": player, "listener": listener,
             "stop": stop}
    for node in alive:
        executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    yield nodes, checkpoints, buffer_path
    executor.shutdown()
    spinner.join(timeout=10.0)
    for node in alive:
        node.destroy_node()


def test_bag_through_labeler_trainer_predictor(online, synthetic_bag):
    nodes, checkpoints, buffer_path = online
    labeler, trainer, predictor, player = (nodes[k] for k in ("labeler", "trainer", "predictor", "player"))
    listener = nodes["listener"]
    # Everything matched before playing: the LiDAR by labeler + predictor, every camera by the labeler.
    camera_topics = [c.image_topic for c in labeler.config.topics.cameras]
    assert _wait(lambda: player.count_subscribers("/lidar_top") >= 2 and player.count_subscribers("/tf") >= 2
                 and all(player.count_subscribers(t) >= 1 for t in camera_topics), 20.0)
    assert _wait(lambda: all(listener.node.count_publishers(t) >= 1 for t in listener.received), 20.0)

    stats = player.play()
    assert _wait(lambda: labeler.counts["windows_written"] >= 2, 45.0), labeler.health().values
    assert _wait(lambda: trainer.counts["checkpoints"] >= 1 and predictor.counts["reloads"] >= 1, 30.0), \
        (trainer.health().values, predictor.health().values)
    assert _wait(lambda: set(NODES) <= set(listener.healths()), 5.0)
    # The trainer's diagnostics report its steps on their own period: wait for one that does before stopping it.
    assert _wait(lambda: any(int(h.values["steps"]) >= 1
                             for h in listener.healths().get("selfsup_motion/trainer", [])), 10.0)
    nodes["stop"](trainer)  # destroy_node writes the final checkpoint

    sweeps = [m.data for m in read_bag(synthetic_bag, ["/lidar_top"])]
    assert stats.messages > len(sweeps) and all(isinstance(s, Sweep) for s in sweeps)
    sweep_stamps = {s.stamp_ns for s in sweeps}

    # The predictor: BEV motion in base_link at input sweep stamps, the 128 x 128 grid and the model's horizons.
    flows = [flow_grid_to_bev_motion(m) for m in listener.received["/motion/bev_flow"]]
    assert len(flows) >= 3, str(predictor.health().values)  # it predicts on the newest sweep it can keep up with
    for motion in flows:
        assert motion.frame_id == "base_link"
        assert motion.stamp_ns in sweep_stamps
        assert motion.horizons_s == (0.5, 1.0, -0.5)
        assert motion.displacement.shape == (3, 128, 128, 2) and np.isfinite(motion.displacement).all()
        assert motion.grid.cell_size == 0.25 and motion.grid.x_range == (-16.0, 16.0)
        assert motion.valid.any()
    assert [m.stamp_ns for m in flows] == sorted({m.stamp_ns for m in flows}), "stamps repeat or go back"
    assert flows[0].stamp_ns >= min(sweep_stamps) + 10**9 - 3 * 10**7, "predicted before 1 s of input history"
    first_id = flows[0].checkpoint_id
    assert first_id.startswith("motionnet-v000001")
    for topic in ("/motion/speed", "/motion/moving", "/motion/arrows", "/motion/flow_image"):
        assert listener.received[topic], f"nothing on {topic}"
    speed = listener.received["/motion/speed"][-1]
    assert (speed.header.frame_id, speed.info.width, speed.info.height) == ("base_link", 128, 128)
    assert len(speed.data) == 128 * 128
    image = listener.received["/motion/flow_image"][-1]
    assert (image.width, image.height) == (128, 128)

    # Diagnostics from all three nodes, with what each one did.
    healths = listener.healths()
    assert int(healths["selfsup_motion/labeler"][-1].values["windows_labelled"]) >= 2
    assert int(healths["selfsup_motion/predictor"][-1].values["predictions"]) >= 1
    assert max(int(h.values["steps"]) for h in healths["selfsup_motion/trainer"]) >= 1

    # The replay buffer: the labeler's windows, each readable and at a sweep stamp with the configured frames.
    with ReplayBuffer(buffer_path, readonly=True) as buffer:
        metas = buffer.metadata_since(0)
        assert len(metas) == labeler.counts["windows_written"] >= 2
        for meta in metas:
            window = LabelledWindow.from_bytes(buffer.get(meta.seq).payload)
            assert window.stamp_ns == meta.stamp_ns and window.stamp_ns in sweep_stamps
            assert set(window.frame_stamps_ns.tolist()) <= sweep_stamps
            assert list(window.frame_offsets) == [0.0, -0.5, 0.5, 1.0]
            assert all(len(p) > 100 and np.isfinite(p).all() for p in window.frame_points)

    # The trainer: steps taken, versioned checkpoints (the last at shutdown) that the predictor picked up.
    assert trainer.trainer.stats.steps >= 1
    versions = [v for v, _ in list_checkpoints(checkpoints)]
    assert versions[0] == 1 and len(versions) >= 2  # the initial one, then the trainer's
    final = load_checkpoint(checkpoints)
    assert final.step == trainer.trainer.stats.steps
    assert all(torch.isfinite(t).all() for t in final.model_state.values())
    assert predictor.counts["reloads"] >= 1 and predictor.health().values["model_version"] != first_id
    served = list_checkpoints(checkpoints / "serving")  # the starting weights, then what the trainer served
    assert len(served) >= 2 and load_checkpoint(served[-1][1]).extra["verdict"] == "unchecked"
