"""Checkpoints: round trip with resume, versions and retention, NaN refusal, damaged files, kill -9 during a save."""

from __future__ import annotations

import os
import random
import re
import signal
import subprocess
import sys
import time

import pytest
import torch

from selfsup_motion_ros.training.checkpoint import (
    CheckpointError,
    checkpoint_filename,
    latest_checkpoint,
    list_checkpoints,
    load_checkpoint,
    load_newest_readable,
    save_checkpoint,
)

torch.set_num_threads(1)

CONFIG = {"model": {"channels": [32, 64], "dropout": 0.1}, "grid": {"cell_size": 0.25}, "horizons": (0.5, 1.0)}


def _model() -> torch.nn.Module:
    torch.manual_seed(0)
    return torch.nn.Sequential(torch.nn.Linear(6, 16), torch.nn.BatchNorm1d(16), torch.nn.ReLU(),
                               torch.nn.Linear(16, 2))


def _train(model, optimizer, scheduler, steps: int, seed: int) -> None:
    gen = torch.Generator().manual_seed(seed)
    for _ in range(steps):
        x = torch.randn(8, 6, generator=gen)
        loss = model(x).pow(2).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        scheduler.step()


def _setup():
    model = _model()
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-2)
    scheduler = torch.optim.lr_scheduler.StepLR(optimizer, step_size=2, gamma=0.5)
    return model, optimizer, scheduler


def _save_small(directory, step: int, **kwargs):
    model = _model()
    return save_checkpoint(directory, model_state=model.state_dict(), config=CONFIG, step=step, **kwargs)


def test_round_trip_resumes_training_exactly(tmp_path):
    model, optimizer, scheduler = _setup()
    _train(model, optimizer, scheduler, steps=3, seed=1)
    path = save_checkpoint(tmp_path, model_state=model.state_dict(), optimizer_state=optimizer.state_dict(),
                           scheduler_state=scheduler.state_dict(), config=CONFIG, step=3, epoch=1,
                           extra={"losses": [0.5, 0.25], "ema": torch.ones(2)})
    assert path == tmp_path / "motionnet-v000001.pt"

    ckpt = load_checkpoint(tmp_path)
    assert ckpt.path == path and ckpt.version == 1
    assert re.fullmatch(r"motionnet-v000001-[0-9a-f]{8}", ckpt.checkpoint_id)
    assert (ckpt.step, ckpt.epoch, ckpt.config) == (3, 1, CONFIG)
    assert ckpt.extra["losses"] == [0.5, 0.25] and torch.equal(ckpt.extra["ema"], torch.ones(2))
    assert abs(ckpt.wall_time - time.time()) < 60
    for key, value in model.state_dict().items():
        assert torch.equal(ckpt.model_state[key], value), key

    restored, restored_opt, restored_sched = _setup()
    restored.load_state_dict(ckpt.model_state)
    restored_opt.load_state_dict(ckpt.optimizer_state)
    restored_sched.load_state_dict(ckpt.scheduler_state)
    assert restored_sched.get_last_lr() == scheduler.get_last_lr() == [5e-3]
    _train(model, optimizer, scheduler, steps=2, seed=2)
    _train(restored, restored_opt, restored_sched, steps=2, seed=2)
    for (key, a), b in zip(model.state_dict().items(), restored.state_dict().values()):
        assert torch.equal(a, b), key  # Adam moments and the LR schedule came back, not just the weights


def test_versions_latest_and_retention(tmp_path):
    assert latest_checkpoint(tmp_path) is None
    assert latest_checkpoint(tmp_path / "missing") is None
    paths = [_save_small(tmp_path, step, keep_last=2) for step in range(5)]
    assert [p.name for p in paths] == [checkpoint_filename("motionnet", v) for v in range(1, 6)]
    assert [v for v, _ in list_checkpoints(tmp_path)] == [4, 5]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["motionnet-v000004.pt", "motionnet-v000005.pt"]
    assert latest_checkpoint(tmp_path) == paths[-1]
    assert load_checkpoint(tmp_path).step == 4
    assert _save_small(tmp_path, 5).name == "motionnet-v000006.pt"  # versions are never reused
    other = _save_small(tmp_path, 0, name="motionnet-small")
    assert other.name == "motionnet-small-v000001.pt" and latest_checkpoint(tmp_path).name == "motionnet-v000006.pt"
    ids = {load_checkpoint(p).checkpoint_id for _, p in list_checkpoints(tmp_path)}
    assert len(ids) == 3
    with pytest.raises(ValueError, match="keep_last must be an integer >= 1, got 0"):
        _save_small(tmp_path, 0, keep_last=0)
    with pytest.raises(ValueError, match="checkpoint name must match"):
        _save_small(tmp_path, 0, name="../escape")


def test_non_finite_state_is_refused(tmp_path):
    model, optimizer, scheduler = _setup()
    _train(model, optimizer, scheduler, steps=1, seed=1)
    bad_model = model.state_dict()
    bad_model["3.weight"] = bad_model["3.weight"].clone()
    bad_model["3.weight"][0, 4] = float("nan")
    with pytest.raises(ValueError, match=r"model_state\.3\.weight has 1 NaN/inf of 32 \(shape \(2, 16\)\)"):
        save_checkpoint(tmp_path, model_state=bad_model, config=CONFIG, step=1)

    bad_opt = optimizer.state_dict()
    bad_opt["state"][0]["exp_avg"] = torch.full_like(bad_opt["state"][0]["exp_avg"], float("inf"))
    with pytest.raises(ValueError, match=r"optimizer_state\.state\.0\.exp_avg has 96 NaN/inf"):
        save_checkpoint(tmp_path, model_state=model.state_dict(), optimizer_state=bad_opt, config=CONFIG, step=1)
    with pytest.raises(ValueError, match=r"extra\.loss = nan"):
        save_checkpoint(tmp_path, model_state=model.state_dict(), config=CONFIG, step=1,
                        extra={"loss": float("nan")})
    assert list(tmp_path.iterdir()) == []  # nothing was written, not even a temporary


def test_keys_older_checkpoints_carry_are_dropped_on_load(tmp_path):
    """The labels' ego box moved from the LiDAR frame to base_link under new names: an older checkpoint's config
    still loads, with the current defaults in their place."""
    from selfsup_motion_ros.config import load_config

    old = {"labels": {"window": {"ego_box_x": [-0.9, 0.9], "ego_box_y": [-1.7, 2.5], "stride": 0.5}}, **CONFIG}
    path = save_checkpoint(tmp_path, model_state=_model().state_dict(), config=old, step=0)
    config = load_checkpoint(path).config
    assert config["labels"]["window"] == {"stride": 0.5} and config["grid"] == CONFIG["grid"]
    assert load_config(overrides={"labels": config["labels"]}).labels.window.ego_x_range == (-0.76, 3.45)


def test_bad_arguments(tmp_path):
    model = _model()
    with pytest.raises(ValueError, match=r"config\.f must be plain data .* got builtin_function_or_method"):
        save_checkpoint(tmp_path, model_state=model.state_dict(), config={"f": print}, step=0)
    with pytest.raises(ValueError, match="config must be a mapping"):
        save_checkpoint(tmp_path, model_state=model.state_dict(), config=[1], step=0)
    with pytest.raises(ValueError, match="model_state must be a non-empty mapping"):
        save_checkpoint(tmp_path, model_state={}, config=CONFIG, step=0)
    with pytest.raises(ValueError, match="step must be an integer >= 0, got -1"):
        save_checkpoint(tmp_path, model_state=model.state_dict(), config=CONFIG, step=-1)


def test_damaged_and_foreign_files(tmp_path):
    with pytest.raises(FileNotFoundError, match="no motionnet-v\\*.pt checkpoint"):
        load_checkpoint(tmp_path)
    with pytest.raises(FileNotFoundError, match="checkpoint not found"):
        load_checkpoint(tmp_path / "motionnet-v000009.pt")

    big = {"weight": torch.arange(200_000, dtype=torch.float32)}
    path = save_checkpoint(tmp_path / "a", model_state=big, config=CONFIG, step=0)
    data = path.read_bytes()

    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="truncated.pt: not a readable checkpoint"):
        load_checkpoint(truncated)

    flipped = bytearray(data)
    middle = data.index(torch.arange(1000, 1010, dtype=torch.float32).numpy().tobytes())
    flipped[middle:middle + 8] = b"\xff" * 8
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(bytes(flipped))
    with pytest.raises(CheckpointError, match="corrupt.pt: model state digest .* does not match"):
        load_checkpoint(corrupt)

    foreign = tmp_path / "foreign.pt"
    torch.save({"state_dict": big}, foreign)
    with pytest.raises(CheckpointError, match="not a selfsup_motion_ros.checkpoint file"):
        load_checkpoint(foreign)
    text = tmp_path / "text.pt"
    text.write_text("hello")
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        load_checkpoint(text)


# The child saves v1, then blocks inside the fsync of the v2 temporary until it is killed.
BLOCKED_SAVER_SRC = """
import os, sys, time, torch
from selfsup_motion_ros.training import checkpoint
directory = sys.argv[1]
state = {"w": torch.zeros(1000)}
checkpoint.save_checkpoint(directory, model_state=state, config={}, step=1)
real_fsync = os.fsync
def blocking_fsync(fd):
    real_fsync(fd)
    if os.path.basename(os.readlink(f"/proc/self/fd/{fd}")).endswith(".tmp"):
        print("in-fsync", flush=True)
        time.sleep(60)
checkpoint.os.fsync = blocking_fsync
checkpoint.save_checkpoint(directory, model_state={"w": torch.ones(1000)}, config={}, step=2)
"""

LOOP_SAVER_SRC = """
import sys, torch
from selfsup_motion_ros.training.checkpoint import save_checkpoint
torch.set_num_threads(1)
def save(step):
    save_checkpoint(sys.argv[1], model_state={"w": torch.full((1_000_000,), float(step))}, config={"s": step},
                    step=step, keep_last=3)
save(1)
print("ready", flush=True)  # one checkpoint exists before the kill can land
step = 1
while True:
    step += 1
    save(step)
"""


def test_kill_9_inside_save_keeps_previous_latest(tmp_path):
    child = subprocess.Popen([sys.executable, "-c", BLOCKED_SAVER_SRC, str(tmp_path)], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    try:
        line = child.stdout.readline()
        assert line.strip() == "in-fsync", child.stderr.read()
        os.kill(child.pid, signal.SIGKILL)
    finally:
        child.kill()
        child.wait()
    temporaries = [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")]
    assert temporaries == [f".motionnet-v000002.pt.{child.pid}.tmp"]  # the kill landed mid-save
    assert latest_checkpoint(tmp_path) == tmp_path / "motionnet-v000001.pt"
    ckpt = load_checkpoint(tmp_path)
    assert ckpt.step == 1 and torch.equal(ckpt.model_state["w"], torch.zeros(1000))
    assert _save_small(tmp_path, 2).name == "motionnet-v000002.pt"  # the next save reuses v2, clears the temporary
    assert sorted(p.name for p in tmp_path.iterdir()) == ["motionnet-v000001.pt", "motionnet-v000002.pt"]


def test_kill_9_at_random_moments_never_exposes_partial_files(tmp_path):
    delays = random.Random(99)
    for _ in range(3):
        child = subprocess.Popen([sys.executable, "-c", LOOP_SAVER_SRC, str(tmp_path)], stdout=subprocess.PIPE,
                                 stderr=subprocess.PIPE, text=True)
        assert child.stdout.readline().strip() == "ready", child.stderr.read()
        time.sleep(delays.uniform(0.2, 0.6))
        os.kill(child.pid, signal.SIGKILL)
        child.wait()
        found = list_checkpoints(tmp_path)
        assert 1 <= len(found) <= 4, found  # keep_last=3, plus one saved but not yet pruned
        for version, path in found:
            ckpt = load_checkpoint(path)
            assert ckpt.version == version and ckpt.step == ckpt.config["s"]
            assert torch.equal(ckpt.model_state["w"], torch.full((1_000_000,), float(ckpt.step)))


def test_a_damaged_newest_checkpoint_falls_back_to_the_previous_good_one(tmp_path):
    first = _save_small(tmp_path, step=1)
    second = _save_small(tmp_path, step=2)
    second.write_bytes(second.read_bytes()[: second.stat().st_size // 2])  # truncated by a crash
    checkpoint, unreadable = load_newest_readable(tmp_path)
    assert checkpoint.path == first and checkpoint.step == 1
    assert len(unreadable) == 1 and second.name in unreadable[0]
    first.write_bytes(b"garbage")
    with pytest.raises(CheckpointError, match="none of the 2 checkpoints"):
        load_newest_readable(tmp_path)
    with pytest.raises(FileNotFoundError, match="no motionnet"):
        load_newest_readable(tmp_path / "empty")
