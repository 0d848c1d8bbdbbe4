"""Prepare a training data set, resumably: for each scene seed, simulate a bag (with the scene mix), label it, add
oracle labels and ground truth, and write one sample shard; then the bag may go. Recorded bags with ground truth
(converted nuScenes, a simulated bag of another rig) are sharded the same way, one shard per bag.

Layout of ``out``::

    shards/scene-<seed>.npz    one per finished scene (written atomically: a shard that exists is complete)
    shards/bag-<name>.npz      one per recorded bag (``prepare_bags``; ``bag_name``: its directory's name or
                               its file's stem)
    bags/scene-<seed>/         the scene's bag while it is being labelled (kept with ``keep_bags``)
    dataset.json               scenes, windows per scene, the config the set was made with

An interrupted run is resumed by running it again: finished shards are kept, a half-written bag is made anew.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from selfsup_motion_ros.config import Config
from selfsup_motion_ros.core.config import to_dict
from selfsup_motion_ros.core.types import BoxSet
from selfsup_motion_ros.data.bag import BagReader
from selfsup_motion_ros.data.gt_motion import unique_box_sets
from selfsup_motion_ros.data.gt_samples import require_ground_truth
from selfsup_motion_ros.data.simulated import simulate_to_bag
from selfsup_motion_ros.labels.offline import label_bag
from selfsup_motion_ros.sim.mix import SceneMix, mixed_scene_config
from selfsup_motion_ros.training.samples import SampleShard, TrainingSample, make_sample

SUMMARY_NAME = "dataset.json"
# The config sections a shard depends on: a data set resumed with other values would mix two kinds of windows.
DATA_SECTIONS = ("grid", "topics", "labels", "sim", "eval")


@dataclass
class PreparedScene:
    """What one scene gave: ``scene`` is its seed (simulated) or its bag's name (recorded); ``windows`` the samples
    in its shard, ``skipped_windows`` the labelled windows left out for want of ground truth to the 1 s horizon
    (0 when the shard was ``reused``)."""

    scene: str
    windows: int
    skipped_windows: int
    reused: bool


def shard_path(out: str | Path, seed: int) -> Path:
    """The shard of simulated scene ``seed`` in data set ``out``."""
    return Path(out) / "shards" / f"scene-{seed:04d}.npz"


def bag_name(bag: str | Path) -> str:
    """A recorded bag's scene name: its directory's name, or its file's without the suffix (.mcap, .db3)."""
    path = Path(bag).resolve()
    return path.name if path.is_dir() else path.stem


def bag_shard_path(out: str | Path, bag: str | Path) -> Path:
    """The shard of recorded ``bag`` in data set ``out``."""
    return Path(out) / "shards" / f"bag-{bag_name(bag)}.npz"


def _reused(shard: Path, scene: str, *, bag: Path | None = None) -> PreparedScene:
    """The finished ``shard`` of ``scene``; for a recorded ``bag``, refused when the shard was made from another."""
    existing = SampleShard(shard)
    try:
        made_from = existing.info.get("bag")
        if bag is not None and made_from != str(bag.resolve()):
            raise ValueError(f"{shard} was made from {made_from}, not {bag.resolve()}: two bags of one name "
                             f"(give another --out, or remove the shard)")
        return PreparedScene(scene, len(existing), 0, reused=True)
    finally:
        existing.close()


def _shard_bag(bag: Path, shard: Path, config: Config, *, info: dict, progress: bool) -> tuple[int, int]:
    """Label ``bag``, add oracle labels and ground truth from its boxes, write the samples to ``shard`` (with
    ``info``); returns (samples written, windows without ground truth to the 1 s horizon)."""
    box_sets: list[BoxSet] = []
    windows = list(label_bag(bag, config, on_boxes=box_sets.append, progress=progress))
    box_sets = unique_box_sets(box_sets)
    samples: list[TrainingSample] = []
    skipped = 0
    for window in windows:
        try:
            samples.append(make_sample(window, box_sets, config.grid, box_margin=config.eval.box_margin_m))
        except ValueError:  # the boxes end before the window's last frame or horizon
            skipped += 1
    if not samples:
        raise ValueError(f"{bag}: {len(windows)} windows labelled, none with ground truth to its 1 s horizon; is "
                         f"the scene longer than the window span?")
    SampleShard.write(shard, samples, info=info)
    return len(samples), skipped


def prepare_scene(out: str | Path, *, seed: int, duration_s: float, config: Config, mix: SceneMix | None,
                  workers: int = 1, keep_bag: bool = False, progress: bool = False) -> PreparedScene:
    """Simulate, label and shard one scene (or reuse its shard when it is already there)."""
    shard = shard_path(out, seed)
    if shard.is_file():
        return _reused(shard, str(seed))
    bag = Path(out) / "bags" / f"scene-{seed:04d}"
    partial = bag.with_name(f".{bag.name}.partial")
    shutil.rmtree(partial, ignore_errors=True)
    if not bag.is_dir():
        partial.parent.mkdir(parents=True, exist_ok=True)
        sim = mixed_scene_config(config.sim, seed=seed, mix=mix) if mix is not None else config.sim
        simulate_to_bag(dataclasses.replace(config, sim=sim), seed=seed, duration_s=duration_s, out=partial,
                        workers=workers, progress=progress)
        partial.rename(bag)
    count, skipped = _shard_bag(bag, shard, config, info={"seed": seed, "duration_s": duration_s},
                                progress=progress)
    if not keep_bag:
        shutil.rmtree(bag)
    return PreparedScene(str(seed), count, skipped, reused=False)


def prepare_dataset(out: str | Path, *, seeds: Sequence[int], duration_s: float, config: Config,
                    mix: SceneMix | None = SceneMix(), workers: int = 1, keep_bags: bool = False,
                    progress: bool = True) -> list[PreparedScene]:
    """Every scene of ``seeds`` into ``out`` (see the module docstring); returns what each scene gave."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    _check_resumable(out, config)
    done: list[PreparedScene] = []
    bar = tqdm(seeds, desc="scenes", unit="scene", disable=not progress, dynamic_ncols=True)
    for seed in bar:
        done.append(prepare_scene(out, seed=int(seed), duration_s=duration_s, config=config, mix=mix,
                                  workers=workers, keep_bag=keep_bags))
        bar.set_postfix(windows=sum(s.windows for s in done), refresh=False)
        _write_summary(out, done, duration_s=duration_s, config=config, mix=mix)
    return done


def prepare_bags(out: str | Path, *, bags: Sequence[str | Path], config: Config, progress: bool = True
                 ) -> list[PreparedScene]:
    """A data set of recorded bags with ground truth (one shard each, ``bag_shard_path``), resumable like
    ``prepare_dataset``: the oracle and supervised rows on a rig's own recordings. Every bag not sharded yet is
    checked for its ground truth (from its index) before any is labelled.

    Args:
        out: the data set's directory (may hold simulated scenes' shards of the same data settings too).
        bags: bag directories or files (.mcap, .db3) of ``config.topics``, with ground truth.
        config: labels, grid, topics and eval settings (``DATA_SECTIONS``).

    Raises:
        ValueError: two bags of one name, a bag without ground truth, a shard of that name made from another bag,
            or ``out`` made with other data settings.
    """
    out = Path(out)
    bags = [Path(b) for b in bags]
    names = [bag_name(b) for b in bags]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ValueError(f"bags named {twice} are given twice (or two bags share a name): each bag's shard is named "
                         f"by it")
    for bag in bags:
        if not bag_shard_path(out, bag).is_file():
            with BagReader(bag, topics=config.topics.in_root()) as reader:
                require_ground_truth(reader, config)
    out.mkdir(parents=True, exist_ok=True)
    _check_resumable(out, config)
    done: list[PreparedScene] = []
    bar = tqdm(zip(bags, names), total=len(bags), desc="bags", unit="bag", disable=not progress,
               dynamic_ncols=True)
    for bag, name in bar:
        shard = bag_shard_path(out, bag)
        if shard.is_file():
            done.append(_reused(shard, name, bag=bag))
        else:
            count, skipped = _shard_bag(bag, shard, config, info={"bag": str(bag.resolve())}, progress=progress)
            done.append(PreparedScene(name, count, skipped, reused=False))
        bar.set_postfix(windows=sum(s.windows for s in done), refresh=False)
        _write_summary(out, done, duration_s=None, config=config, mix=None)
    return done


def _check_resumable(out: Path, config: Config) -> None:
    """Refuse to add to a data set made with other data settings (``DATA_SECTIONS``), naming what differs."""
    summary = out / SUMMARY_NAME
    if not summary.exists():
        return
    made = json.loads(summary.read_text()).get("config", {})
    now = json.loads(json.dumps(to_dict(config)))  # tuples as lists, as the summary holds them
    differ = [f"{key}: {there!r} there, {here!r} now"
              for section in DATA_SECTIONS
              for key, there, here in _differences(made.get(section), now[section], section)]
    if differ:
        raise ValueError(f"{out} was made with other data settings ({'; '.join(differ[:4])}"
                         f"{'; ...' if len(differ) > 4 else ''}): give another --out or remove it")


def _differences(there, here, key: str) -> list[tuple[str, object, object]]:
    """(dotted key, value there, value here) of every leaf where two config dicts differ; a missing one is None."""
    if isinstance(there, dict) and isinstance(here, dict):
        return [d for k in sorted(set(there) | set(here))
                for d in _differences(there.get(k), here.get(k), f"{key}.{k}")]
    return [] if there == here else [(key, there, here)]


def _write_summary(out: Path, scenes: Sequence[PreparedScene], *, duration_s: float | None, config: Config,
                   mix: SceneMix | None) -> None:
    """dataset.json: the scenes of this run merged with those an earlier run left in ``out`` (their shards stay);
    the scene length and mix of simulated scenes are kept when this run shards recorded bags."""
    path = out / SUMMARY_NAME
    before = json.loads(path.read_text()) if path.exists() else {}
    per_scene = {**before.get("per_scene", {}), **{s.scene: s.windows for s in scenes}}
    summary = {"scenes": len(per_scene), "windows": sum(per_scene.values()),
               "duration_s": duration_s if duration_s is not None else before.get("duration_s"),
               "per_scene": per_scene,
               "mix": dataclasses.asdict(mix) if mix is not None else before.get("mix"), "config": to_dict(config)}
    tmp = out / f".{SUMMARY_NAME}.tmp"
    tmp.write_text(json.dumps(summary, indent=1))
    tmp.replace(path)
