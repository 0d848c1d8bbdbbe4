"""The inference benchmarks' input: the model's input frames of real sweeps, from a bag given on the command line
or, without one, from a short synthetic scene simulated for the run (so ``make bench`` needs no arguments); and the
model they time: a checkpoint or the untrained paper-sized network."""

from __future__ import annotations

import argparse
import itertools
import tempfile
from pathlib import Path

import numpy as np

from selfsup_motion_ros.config import Config, load_config
from selfsup_motion_ros.data.gt_samples import GtSample, gt_samples
from selfsup_motion_ros.data.simulated import simulate_to_bag
from selfsup_motion_ros.inference import MotionPredictor
from selfsup_motion_ros.model.builder import build_model

SCENE_S = 4.0  # about 15 s to simulate on 2 cores
SHIPPED = Path(__file__).resolve().parents[1] / "models" / "cpu-small"


def scene_samples(bag: str | Path | None, config: Config, *, count: int | None = None, seed: int = 11,
                  presets: tuple[str, ...] = ()) -> list[GtSample]:
    """The first ``count`` (all when None) evaluable sweeps of ``bag``, read with ``config``; without a bag, of a
    ``SCENE_S`` synthetic scene of ``seed`` seen by the rig of ``presets``. Exits with a message when there is none."""
    with tempfile.TemporaryDirectory() as tmp:
        if bag is None:
            bag = Path(tmp) / f"scene-{seed}"
            simulate_to_bag(load_config(presets=list(presets)), seed=seed, duration_s=SCENE_S, out=bag)
        samples = list(itertools.islice(gt_samples(bag, config, progress=False), count))
    if not samples:
        raise SystemExit(f"no evaluable input in {bag} (poses and 1 s of history are needed)")
    return samples


def scene_inputs(bag: str | Path | None, config: Config, *, count: int, seed: int = 11,
                 presets: tuple[str, ...] = ()) -> list[list[np.ndarray]]:
    """The input frames (``MotionPredictor.predict``'s) of ``scene_samples``."""
    return [s.frames for s in scene_samples(bag, config, count=count, seed=seed, presets=presets)]


def model_arguments(description: str, *, repeats: int) -> argparse.ArgumentParser:
    """The command line of a benchmark of one model on one bag: BAG, --checkpoint, --full, --threads, --repeats."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("bag", nargs="?", help="bag of real sweeps (default: a simulated scene)")
    parser.add_argument("--checkpoint", default=str(SHIPPED))
    parser.add_argument("--full", action="store_true", help="the paper-sized network (untrained) instead")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=repeats)
    return parser


def benchmarked_predictor(args: argparse.Namespace) -> MotionPredictor:
    """The predictor of ``model_arguments``: ``--checkpoint``'s, or with ``--full`` the paper-sized network of the
    default config, untrained."""
    if args.full:
        config = load_config()
        return MotionPredictor(build_model(config.model, config.grid), config=config, checkpoint_id="untrained")
    return MotionPredictor.from_checkpoint(args.checkpoint)
