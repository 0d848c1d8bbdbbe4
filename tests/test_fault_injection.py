"""kill -9 of a training process at random moments: every checkpoint left is whole, and the next process resumes
at the newest one's step with its optimiser state (fresh processes, never a fork of this one)."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time

import pytest

from selfsup_motion_ros.training.checkpoint import list_checkpoints, load_checkpoint, load_newest_readable

TRAINER_SRC = r"""
import sys
import numpy as np
import torch
from selfsup_motion_ros.config import load_config
from selfsup_motion_ros.data.gt_samples import GtSample
from selfsup_motion_ros.training.trainer import Trainer

config = load_config(overrides={
    "grid": {"x_range": [-8.0, 8.0], "y_range": [-8.0, 8.0], "cell_size": 0.5},
    "model": {"width_mult": 0.125, "pillar_channels": 8},
    "train": {"mode": "supervised", "batch_size": 2, "lr": 1e-3, "num_threads": 1, "keep_checkpoints": 3,
              "checkpoint_every_steps": 1, "prefetch": False}})
trainer = Trainer.resume_or_new(config, sys.argv[1])
state = trainer.optimizer.state_dict()["state"]
adam_steps = int(state[0]["step"]) if state else 0
print(f"resumed {trainer.stats.steps} {adam_steps}", flush=True)
rng = np.random.default_rng(trainer.stats.steps)

def sample():
    frames = [np.c_[rng.uniform(-7, 7, (300, 2)), rng.uniform(-2, 0, (300, 1)), rng.random((300, 1))]
              .astype(np.float32) for _ in range(3)]
    shape = (32, 32)
    return GtSample(stamp_ns=0, frames=frames, displacement=rng.normal(size=(3, *shape, 2)).astype(np.float32),
                    valid=np.ones(shape, bool), non_empty=np.ones(shape, bool), foreground=np.ones(shape, bool),
                    horizons_s=(0.5, 1.0, -0.5))

while True:
    result = trainer.step([sample(), sample()])
    assert result.skipped is None, result
    trainer.save(sys.argv[1])
    print(f"step {trainer.stats.steps}", flush=True)
"""


def _start(directory) -> tuple[subprocess.Popen, int, int]:
    child = subprocess.Popen([sys.executable, "-c", TRAINER_SRC, str(directory)], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    line = child.stdout.readline().split()
    assert line and line[0] == "resumed", child.stderr.read() if child.poll() is not None else line
    return child, int(line[1]), int(line[2])


def test_training_killed_at_random_moments_resumes_where_its_newest_checkpoint_stopped(tmp_path):
    delays = random.Random(7)
    saved = 0
    for _ in range(3):
        child, resumed_step, adam_steps = _start(tmp_path)
        try:
            assert resumed_step == saved and adam_steps == saved  # steps and Adam's state continue, not restart
            assert child.stdout.readline().startswith("step ")  # at least one step of its own before the kill
            time.sleep(delays.uniform(0.1, 0.8))
            os.kill(child.pid, signal.SIGKILL)
            child.wait(timeout=30)
        finally:
            if child.poll() is None:
                child.kill()
                child.wait()
        assert child.returncode == -signal.SIGKILL
        checkpoint, unreadable = load_newest_readable(tmp_path)
        assert unreadable == []
        for _, path in list_checkpoints(tmp_path):  # every file there is whole
            assert load_checkpoint(path).step <= checkpoint.step
        assert checkpoint.step > saved
        saved = checkpoint.step
    child, resumed_step, adam_steps = _start(tmp_path)
    child.kill()
    child.wait()
    assert resumed_step == adam_steps == saved


def _committed_windows(path) -> list[int]:
    """Stamps of every window in the replay buffer at ``path``, each decoded in full (a torn one raises)."""
    from selfsup_motion_ros.labels.window import LabelledWindow
    from selfsup_motion_ros.training.replay_buffer import ReplayBuffer

    if not path.exists():
        return []
    with ReplayBuffer(path, readonly=True) as buffer:
        return [LabelledWindow.from_bytes(buffer.get(m.seq).payload).stamp_ns for m in buffer.metadata_since(0)]


@pytest.mark.flaky(reruns=2)  # a real rclpy graph on a loaded 2-core machine: a missed deadline is retried
def test_labeler_killed_at_random_moments_keeps_every_stored_window_and_labels_on(ros_context, tmp_path,
                                                                                 synthetic_bag):
    """A bag played over DDS into a labeler process that is killed with SIGKILL at a random moment after it stored
    a window, twice, then started again: every window it had stored survives whole and unchanged, and each new
    labeler process adds windows to the same buffer."""
    import threading

    import yaml
    from rclpy.executors import SingleThreadedExecutor

    from selfsup_motion_ros.config import load_config
    from selfsup_motion_ros.nodes.player import BagPlayer

    config_file = tmp_path / "labeler.yaml"
    config_file.write_text(yaml.safe_dump({"grid": {"x_range": [-16.0, 16.0], "y_range": [-16.0, 16.0]},
                                           "labels": {"flow": {"dis_preset": "ultrafast"}}}))
    buffer_path = tmp_path / "replay.sqlite"
    topics = load_config(config_file).topics
    inputs = [topics.lidar, topics.tf, topics.tf_static] + [t for cam in topics.cameras
                                                            for t in (cam.image_topic, cam.info_topic)]
    command = [sys.executable, "-m", "selfsup_motion_ros.nodes.labeler", "--ros-args",
               "-p", f"config_file:={config_file}", "-p", f"buffer_path:={buffer_path}", "-p", "scene:=killed"]

    def subscribed(player, node_name: str) -> bool:
        """Whether the player's graph holds ``node_name``'s subscription of every input. A killed labeler's
        subscriptions stay in the graph until its lease runs out, so each round's labeler has a name of its own."""
        return all(any(info.node_name == node_name for info in player.get_subscriptions_info_by_topic(t))
                   for t in inputs)

    delays = random.Random(3)
    stored: list[int] = []
    for round_ in range(3):
        log = tmp_path / f"labeler-{round_}.log"  # a file, not a pipe: a full pipe would block the labeler
        node_name = f"labeler_{round_}"
        with open(log, "w") as out:
            labeler = subprocess.Popen(command + ["-r", f"__node:={node_name}"], stdout=out, stderr=subprocess.STDOUT)
        # The bag again and again until a window comes: a labeler that matched the player late still gets whole
        # passes (it cuts its windows at each time jump).
        player = BagPlayer(synthetic_bag, rate=0.5, clock_hz=0.0, delay_s=0.0, loop=True, context=ros_context)
        executor = SingleThreadedExecutor(context=ros_context)
        executor.add_node(player)
        stop = threading.Event()
        playing = threading.Thread(target=lambda: player.play(stop), daemon=True)
        try:
            deadline = time.monotonic() + 60.0
            while not subscribed(player, node_name):  # every input matched before playing
                assert labeler.poll() is None and time.monotonic() < deadline, log.read_text()[-3000:]
                executor.spin_once(timeout_sec=0.1)
            # The labeler matches the player's publishers a moment after the player sees its subscriptions, and a
            # sample sent before that is lost to it (on a loaded machine its log read "image before any camera_info"
            # and no window came from the 3 s bag): give discovery that moment.
            settled = time.monotonic() + 2.0
            while time.monotonic() < settled:
                executor.spin_once(timeout_sec=0.1)
            playing.start()  # 6 s a pass at 0.5x
            deadline = time.monotonic() + 90.0
            while len(_committed_windows(buffer_path)) <= len(stored) and time.monotonic() < deadline:
                assert labeler.poll() is None, log.read_text()[-3000:]
                executor.spin_once(timeout_sec=0.25)
            now = _committed_windows(buffer_path)
            assert len(now) > len(stored), f"round {round_}: no new window within 90 s:\n" + log.read_text()[-3000:]
            assert now[:len(stored)] == stored  # nothing stored before was lost or changed
            if round_ < 2:
                time.sleep(delays.uniform(0.0, 1.5))  # a random moment of labelling or writing
                os.kill(labeler.pid, signal.SIGKILL)
                labeler.wait(timeout=30)
                assert labeler.returncode == -signal.SIGKILL
            stored = _committed_windows(buffer_path)  # every window decodes: none torn by the kill
            assert stored[:len(now)] == now
        finally:
            stop.set()
            if playing.is_alive():
                playing.join(timeout=15.0)
            executor.shutdown()
            player.destroy_node()
            if labeler.poll() is None:
                labeler.kill()
                labeler.wait()
