"""The prepared training data set and the fast training path: CPU flag detection, scene mix, sample shards,
BEV augmentation, crops, and training steps on crops (shapes, gradients, bad input, hand-computed values)."""

from __future__ import annotations

import dataclasses
import json
import multiprocessing
import os
import runpy
import shutil
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pytest
import torch

from selfsup_motion_ros.commands.dataset import parse_seeds
from selfsup_motion_ros.config import load_config
from selfsup_motion_ros.core.bev import GridConfig
from selfsup_motion_ros.core.cpu import has_native_bf16, parse_cpu_flags
from selfsup_motion_ros.labels.mask import DYNAMIC, IGNORE, STATIC
from selfsup_motion_ros.model.builder import pillar_motionnet
from selfsup_motion_ros.model.inputs import Crop
from selfsup_motion_ros.sim.config import SimConfig
from selfsup_motion_ros.sim.mix import SceneMix, mixed_scene_config
from selfsup_motion_ros.training.augment import _cell_map, augment_sample, dihedral_matrix
from selfsup_motion_ros.training.prepare import prepare_bags, prepare_dataset, shard_path
from selfsup_motion_ros.training.samples import SampleDataset, SampleShard
from selfsup_motion_ros.training.trainer import Trainer, autocast_dtype

SMALL_GRID = GridConfig(x_range=(-8.0, 8.0), y_range=(-8.0, 8.0), cell_size=0.5)  # 32 x 32 cells


def test_cpu_flags_are_read_from_cpuinfo_not_from_torch_capability():
    amx = "processor\t: 0\nflags\t\t: fpu avx2 avx512f amx_bf16 amx_tile\n\nprocessor\t: 1\nflags\t: fpu\n"
    avx2 = "processor\t: 0\nflags\t\t: fpu sse avx2 fma\n"
    assert parse_cpu_flags(amx) == {"fpu", "avx2", "avx512f", "amx_bf16", "amx_tile"}
    assert has_native_bf16(parse_cpu_flags(amx)) and not has_native_bf16(parse_cpu_flags(avx2))
    assert has_native_bf16(frozenset({"avx512_bf16"}))
    assert parse_cpu_flags("no flags here") == frozenset()


def test_precision_is_never_emulated_bf16(monkeypatch):
    import selfsup_motion_ros.training.trainer as trainer_module

    monkeypatch.setattr(trainer_module, "has_native_bf16", lambda: False)
    assert autocast_dtype("auto", "cpu") is None
    assert autocast_dtype("fp32", "cpu") is None
    with pytest.raises(ValueError, match="no native bf16"):
        autocast_dtype("bf16", "cpu")
    monkeypatch.setattr(trainer_module, "has_native_bf16", lambda: True)
    assert autocast_dtype("auto", "cpu") is torch.bfloat16


def test_seeds_parse_and_bad_text_is_refused():
    assert parse_seeds("1-3,7,5-6") == [1, 2, 3, 5, 6, 7]
    for bad in ("3-1", "a", "1-", "-2", ""):
        with pytest.raises(ValueError, match="seeds"):
            parse_seeds(bad)


def test_scene_mix_is_drawn_from_the_seed_and_spans_its_ranges():
    base = SimConfig()
    one, again = (mixed_scene_config(base, seed=3, mix=SceneMix()) for _ in range(2))
    assert one == again
    configs = [mixed_scene_config(base, seed=s, mix=SceneMix()) for s in range(40)]
    speeds = [c.ego.max_speed for c in configs]
    cars = [c.world.cars for c in configs]
    assert min(speeds) < 7 and max(speeds) > 13 and all(4 <= v <= 16 for v in speeds)
    assert min(cars) < base.world.cars < max(cars)
    assert all(c.ego.cruise_min <= c.ego.max_speed for c in configs)
    with pytest.raises(ValueError, match="density"):
        SceneMix(density=(2.0, 1.0))


def test_dihedral_transforms_map_cells_and_vectors_consistently():
    # Hand-computed: a quarter turn sends +x to +y.
    np.testing.assert_array_equal(dihedral_matrix(1) @ [1.0, 0.0], [0.0, 1.0])
    np.testing.assert_array_equal(dihedral_matrix(4) @ [0.0, 1.0], [0.0, -1.0])
    grid = SMALL_GRID
    rng = np.random.default_rng(0)
    points = rng.uniform(-7.9, 7.9, (200, 2))
    for index in range(8):
        mapping = _cell_map(grid, index)
        assert sorted(mapping) == list(range(grid.height * grid.width))  # a permutation of the cells
        moved = points @ dihedral_matrix(index).T
        before = grid.linear_cell_of(np.c_[points, np.zeros(200)])
        after = grid.linear_cell_of(np.c_[moved, np.zeros(200)])
        np.testing.assert_array_equal(mapping[before], after)  # the cell of a moved point is the moved cell
    with pytest.raises(ValueError, match="transform index"):
        dihedral_matrix(8)


def test_crop_windows_match_the_full_grid_and_bad_crops_are_refused():
    torch.manual_seed(0)
    model = pillar_motionnet(grid=SMALL_GRID, width_mult=0.125).eval()
    points = torch.cat([torch.rand(600, 2) * 16 - 8, torch.rand(600, 1) * 3 - 2, torch.rand(600, 1)], dim=1)
    frame_index = torch.randint(0, 6, (600,))
    crop = Crop(torch.tensor([[0, 16], [8, 4]]), 16)
    full = model.encoder(points, frame_index, 2)
    torch.testing.assert_close(model.encoder(points, frame_index, 2, crop=crop), crop.crop_maps(full))
    assert model(points, frame_index, 2, crop=crop).shape == (2, 3, 2, 16, 16)
    with pytest.raises(ValueError, match="outside"):
        model.encoder(points, frame_index, 2, crop=Crop(torch.tensor([[0, 20], [0, 0]]), 16))
    with pytest.raises(ValueError, match="multiple of 16"):
        Crop(torch.zeros(2, 2, dtype=torch.long), 20)
    with pytest.raises(ValueError, match="origins"):
        model.encoder(points, frame_index, 2, crop=Crop(torch.zeros(3, 2, dtype=torch.long), 16))


@pytest.fixture(scope="module")
def prepared(tmp_path_factory):
    """A two-scene data set of 3 s scenes at 320 x 180, windows every 0.5 s (about 40 s of CPU)."""
    out = tmp_path_factory.mktemp("dataset")
    config = load_config(overrides={"sim": {"resolution": [320, 180]},
                                    "labels": {"flow": {"dis_preset": "ultrafast"}, "window": {"stride": 0.25}}})
    scenes = prepare_dataset(out, seeds=[4, 9], duration_s=3.0, config=config, progress=False)
    return out, config, scenes


def test_prepared_data_set_is_resumable_and_holds_oracle_and_ground_truth(prepared):
    out, config, scenes = prepared
    assert [s.scene for s in scenes] == ["4", "9"] and all(s.windows >= 2 and not s.reused for s in scenes)
    assert not (out / "bags").exists() or not any((out / "bags").iterdir())  # bags removed once sharded
    again = prepare_dataset(out, seeds=[4, 9], duration_s=3.0, config=config, progress=False)
    assert all(s.reused for s in again) and [s.windows for s in again] == [s.windows for s in scenes]
    # Resumed with other labels, its windows would be of two kinds: refused, naming the setting.
    other = dataclasses.replace(config, labels=dataclasses.replace(
        config.labels, window=dataclasses.replace(config.labels.window, target_margin=0.0)))
    with pytest.raises(ValueError, match=r"labels\.window\.target_margin: 16\.0 there, 0\.0 now"):
        prepare_dataset(out, seeds=[4, 9, 10], duration_s=3.0, config=other, progress=False)
    assert not (out / "shards" / "scene-0010.npz").exists() and len(list((out / "shards").glob("*.npz"))) == 2
    data = SampleDataset([out / "shards"])
    assert len(data) == sum(s.windows for s in scenes)
    sample = data.load([0])[0]
    w = sample.window
    assert [len(m) for m in sample.oracle_masks] == [len(p) for p in w.frame_points]
    assert set(np.unique(np.concatenate(sample.oracle_masks))) <= {0, 1}
    moving0 = sample.oracle_masks[0] == 1
    assert (sample.oracle_pieces[~moving0] == -1).all() and (sample.oracle_pieces[moving0] >= 0).all()
    displacement, valid, foreground = sample.gt_grids(config.grid, (0.5, 1.0, -0.5))
    assert displacement.shape == (3, 256, 256, 2) and valid.sum() == len(sample.gt_cells)
    assert not displacement[:, ~foreground].any()  # background cells do not move
    assert sample.labelled("oracle").frame_masks[0] is not w.frame_masks[0]
    with pytest.raises(ValueError, match="label source"):
        sample.labelled("gt")
    data.close()


def test_recorded_bags_are_sharded_with_oracle_labels_and_ground_truth(synthetic_bag, tmp_path):
    config = load_config(overrides={"labels": {"flow": {"dis_preset": "ultrafast"}, "window": {"stride": 0.25}}})
    out = tmp_path / "recorded"
    # Refused before anything is labelled or written: a bag without the config's ground truth, a name given twice
    # (the same bag, or another of that name).
    elsewhere = dataclasses.replace(config, topics=dataclasses.replace(config.topics, ground_truth="other/objects"))
    with pytest.raises(ValueError, match=r"seed7-3s has no ground truth on /other/objects"):
        prepare_bags(out, bags=[synthetic_bag], config=elsewhere, progress=False)
    namesake = tmp_path / "elsewhere" / synthetic_bag.name
    with pytest.raises(ValueError, match=r"bags named \['seed7-3s'\] are given twice"):
        prepare_bags(out, bags=[synthetic_bag, namesake], config=config, progress=False)
    assert not out.exists()
    scenes = prepare_bags(out, bags=[synthetic_bag], config=config, progress=False)
    assert [s.scene for s in scenes] == ["seed7-3s"] and scenes[0].windows >= 2 and not scenes[0].reused
    assert (out / "shards" / "bag-seed7-3s.npz").is_file() and len(list((out / "shards").iterdir())) == 1
    data = SampleDataset([out / "shards"])
    assert len(data) == scenes[0].windows
    sample = data.load([0])[0]
    data.close()
    assert [len(m) for m in sample.oracle_masks] == [len(p) for p in sample.window.frame_points]
    assert (sample.oracle_masks[0] == DYNAMIC).any() and len(sample.gt_cells) > 0
    summary = json.loads((out / "dataset.json").read_text())
    assert summary["per_scene"] == {"seed7-3s": scenes[0].windows} and summary["mix"] is None
    again = prepare_bags(out, bags=[synthetic_bag], config=config, progress=False)
    assert again[0].reused and again[0].windows == scenes[0].windows
    # Resumed with other labels, or with another bag of a finished shard's name: refused, naming what differs.
    other = dataclasses.replace(config, labels=dataclasses.replace(
        config.labels, window=dataclasses.replace(config.labels.window, target_margin=0.0)))
    with pytest.raises(ValueError, match=r"labels\.window\.target_margin: 16\.0 there, 0\.0 now"):
        prepare_bags(out, bags=[synthetic_bag], config=other, progress=False)
    shutil.copytree(synthetic_bag, namesake)
    with pytest.raises(ValueError, match=r"bag-seed7-3s\.npz was made from .*synthetic.*seed7-3s, not .*elsewhere"):
        prepare_bags(out, bags=[namesake], config=config, progress=False)


def test_oracle_parts_replace_only_the_part_asked_for(prepared):
    """scripts/oracle_parts.py: pseudo labels with one part taken from the oracle's."""
    script = runpy.run_path(str(Path(__file__).parents[1] / "scripts" / "oracle_parts.py"))
    take = script["with_oracle_part"]
    out, _, _ = prepared
    data = SampleDataset([shard_path(out, 4)])
    sample = data.load([0])[0]
    data.close()
    pseudo, oracle = sample.window.frame_masks, sample.oracle_masks
    false_dynamic = [(p == DYNAMIC) & (o == STATIC) for p, o in zip(pseudo, oracle)]
    false_static = [(p == STATIC) & (o == DYNAMIC) for p, o in zip(pseudo, oracle)]
    unlabelled = [p == IGNORE for p in pseudo]
    # Each kind of error occurs in this window, so every replacement below has something to change.
    assert all(any(m.any() for m in kind) for kind in (false_dynamic, false_static, unlabelled))
    masks = take(sample, "masks").window
    assert all((m == o).all() for m, o in zip(masks.frame_masks, oracle))
    assert masks.pieces is sample.window.pieces and take(sample, "masks").key is None
    pieces = take(sample, "pieces").window
    assert (pieces.pieces == sample.oracle_pieces).all() and pieces.frame_masks is sample.window.frame_masks
    for part, replaced in (("false-dynamic", false_dynamic), ("false-static", false_static),
                           ("both", [a | b for a, b in zip(false_dynamic, false_static)]), ("unlabelled", unlabelled)):
        for after, before, truth, where in zip(take(sample, part).window.frame_masks, pseudo, oracle, replaced):
            assert (after[where] == truth[where]).all() and (after[~where] == before[~where]).all(), part
    with pytest.raises(ValueError, match="take must be one of"):
        take(sample, "boxes")


def test_a_broken_shard_is_an_error_naming_the_file(tmp_path):
    bad = tmp_path / "scene-0001.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="scene-0001.npz"):
        SampleShard(bad)
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="no sample shards"):
        SampleDataset([tmp_path / "empty"])


def test_augmented_samples_keep_points_and_ground_truth_together(prepared):
    out, config, _ = prepared
    sample = SampleDataset([shard_path(out, 4)]).load([0])[0]
    for index in (1, 5):
        moved = augment_sample(sample, index, grid=config.grid)
        matrix = dihedral_matrix(index)
        np.testing.assert_allclose(moved.window.frame_points[0][:, :2],
                                   sample.window.frame_points[0][:, :2] @ matrix.T, atol=2e-3)
        np.testing.assert_array_equal(moved.window.frame_points[0][:, 2:], sample.window.frame_points[0][:, 2:])
        np.testing.assert_allclose(moved.gt_displacement, sample.gt_displacement @ matrix.T, atol=1e-5)
        # Each point still sits in a cell whose ground truth is its own cell's, moved.
        before = config.grid.linear_cell_of(sample.window.frame_points[0])
        after = config.grid.linear_cell_of(moved.window.frame_points[0])
        lookup_before = dict(zip(sample.gt_cells.tolist(), range(len(sample.gt_cells))))
        lookup_after = dict(zip(moved.gt_cells.tolist(), range(len(moved.gt_cells))))
        for b, a in list(zip(before, after))[:200]:
            if b in lookup_before:
                assert lookup_after[a] == lookup_before[b]


def test_registration_is_computed_once_per_sample_and_rotates_with_augmentation(prepared):
    from selfsup_motion_ros.training.batches import attach_registration

    out, config, _ = prepared
    config = load_config(overrides={"loss": {"registration_weight": 1.0}, "train": {"labels": "oracle"}})
    data = SampleDataset([out / "shards"])
    samples = data.load([0, len(data) - 1])
    cache = {}
    first = attach_registration(samples, config, cache=cache)
    assert sorted(cache) == sorted((s.key, "oracle") for s in samples) and len({s.key for s in samples}) == 2
    assert all(np.isfinite(s.registered[:, 0]).any() for s in first)  # the scenes' moving objects are registered
    cache[(samples[0].key, "oracle")] = np.full_like(cache[(samples[0].key, "oracle")], 3.0)
    again = attach_registration(samples, config, cache=cache)
    assert (again[0].registered == 3.0).all()  # read from the cache, not recomputed
    for index in (1, 6):
        moved = augment_sample(first[1], index, grid=config.grid)
        np.testing.assert_allclose(moved.registered, first[1].registered @ dihedral_matrix(index).T, atol=1e-6)
    data.close()


def test_registration_workers_register_as_the_trainer_would_and_stop_on_close(prepared):
    # Worker processes (spawned) must give the registrations this process computes, fill the same cache, start only
    # for keyed samples the cache lacks, and be gone after close().
    from selfsup_motion_ros.training.batches import attach_registration

    out, _, _ = prepared
    config = load_config(overrides={"loss": {"registration_weight": 1.0}, "train": {"registration_workers": 1}})
    data = SampleDataset([out / "shards"])
    samples = data.load([0, 1, len(data) - 1])
    here = attach_registration(samples, config)
    trainer = Trainer(config)
    assert trainer._registration_workers([dataclasses.replace(s, key=None) for s in samples]) is None
    trainer.prepare(samples)
    workers = list(trainer._registration_pool._processes.values())
    assert len(workers) == 1 and workers[0].is_alive()
    assert sorted(trainer.registration_cache) == sorted((s.key, "pseudo") for s in samples)
    for s, expected in zip(samples, here):
        np.testing.assert_array_equal(trainer.registration_cache[(s.key, "pseudo")],
                                      expected.registered.astype(np.float16))
    trainer.close()
    assert trainer._registration_pool is None and not workers[0].is_alive()
    # Workers that die (as in a script without a main guard) leave the registration to this thread, said once.
    dying = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"), initializer=os._exit,
                                initargs=(3,))
    with pytest.warns(RuntimeWarning, match="registration workers failed"):
        fallback = attach_registration(samples, config, pool=dying)
    dying.shutdown()
    for got, expected in zip(fallback, here):
        np.testing.assert_array_equal(got.registered, expected.registered)
    data.close()


def test_registrations_are_stored_beside_the_data_set_for_one_setting_and_shard(prepared, tmp_path, capsys):

    from selfsup_motion_ros.training.batches import attach_registration
    from selfsup_motion_ros.training.registration_store import RegistrationStore

    out, _, _ = prepared
    shards = tmp_path / "data" / "shards"  # a copy: touching a shard below must not change the shared set
    shutil.copytree(out / "shards", shards)
    config = load_config(overrides={"loss": {"registration_weight": 1.0}})
    data = SampleDataset([shards])
    samples = data.load([0, len(data) - 1])
    cache = {}
    attach_registration(samples, config, cache=cache)
    assert RegistrationStore(data.shards, config).save(cache) == 2
    assert RegistrationStore(data.shards, config).save(cache) == 2  # a new store knows nothing stored yet
    again = RegistrationStore(data.shards, config)
    loaded = {}
    assert again.load_into(loaded) == 2 and sorted(loaded) == sorted(cache)
    for key in cache:
        np.testing.assert_array_equal(loaded[key], cache[key])
    assert again.save(loaded) == 0  # nothing new: no file rewritten
    other = load_config(overrides={"loss": {"registration_weight": 1.0, "registration": {"max_speed_mps": 30.0}}})
    assert RegistrationStore(data.shards, other).load_into({}) == 0  # other settings, other files
    first = data.shards[0].path
    os.utime(first, ns=(first.stat().st_atime_ns, first.stat().st_mtime_ns + 10**9))  # the shard made anew
    assert RegistrationStore(data.shards, config).load_into({}) == 1
    last = data.shards[-1].path
    again.file_of(last).write_bytes(b"not a zip")  # a file broken by something outside: passed over, said
    assert RegistrationStore(data.shards, config).load_into({}) == 0
    assert "unreadable" in capsys.readouterr().out
    data.close()


@pytest.mark.parametrize("mode,labels,registration", [("self_supervised", "pseudo", 1.0),
                                                      ("self_supervised", "oracle", 0.0), ("supervised", "pseudo", 0.0)])
def test_training_steps_on_crops_give_gradients_everywhere(prepared, mode, labels, registration):
    out, config, _ = prepared
    config = load_config(overrides={"model": {"width_mult": 0.125}, "loss": {"registration_weight": registration},
                                    "train": {"mode": mode, "labels": labels, "batch_size": 2, "crop_cells": 64,
                                              "augment": True, "precision": "fp32", "lr": 1e-3}})
    trainer = Trainer(config)
    data = SampleDataset([out / "shards"])
    samples = data.load([0, len(data) - 1])
    prepared_batch = trainer.prepare(samples, rng=np.random.default_rng(1))
    assert prepared_batch.crop is not None and prepared_batch.crop.size == 64
    before = [p.detach().clone() for p in trainer.model.parameters()]
    result = trainer.step(samples, prepared=prepared_batch)
    assert result.skipped is None and np.isfinite(result.losses["total"]) and result.losses["total"] > 0
    assert ("registration" in result.losses) == (registration > 0)
    changed = [not torch.equal(a, p.detach()) for a, p in zip(before, trainer.model.parameters())]
    assert sum(changed) >= 0.9 * len(changed)
    data.close()


def test_crop_origins_follow_the_labels_dynamic_points(prepared):
    from selfsup_motion_ros.training.batches import crop_origins

    out, config, _ = prepared
    data = SampleDataset([out / "shards"])
    samples = [s for s in data.load(range(len(data))) if (s.oracle_masks[0] == 1).any()][:2]
    rng = np.random.default_rng(0)
    for _ in range(5):
        origins = crop_origins(samples, grid=config.grid, size=64, source="oracle", moving_share=1.0, rng=rng)
        for s, (r, c) in zip(samples, origins):
            rows, cols = config.grid.cell_of(s.window.frame_points[0][s.oracle_masks[0] == 1])
            assert ((rows >= r) & (rows < r + 64) & (cols >= c) & (cols < c + 64)).any()
    data.close()


def test_loss_target_margin_cuts_the_later_frames_and_their_oracle_masks(prepared):
    out, _, _ = prepared
    data = SampleDataset([out / "shards"])
    sample = data.load([0])[0]  # labelled with the default labels.window.target_margin (16 m)
    grid = load_config().grid
    assert not grid.in_crop(sample.window.frame_points[1]).all()  # the data set keeps points beyond the grid
    cut = sample.loss_frames_within(grid.grown(4.0))
    assert cut.window.frame_points[0] is sample.window.frame_points[0]
    for k in range(1, len(cut.window.frame_points)):
        pts = cut.window.frame_points[k]
        keep = grid.grown(4.0).in_crop(sample.window.frame_points[k])
        np.testing.assert_array_equal(pts, sample.window.frame_points[k][keep])
        np.testing.assert_array_equal(cut.oracle_masks[k], sample.oracle_masks[k][keep])
        np.testing.assert_array_equal(cut.window.frame_masks[k], sample.window.frame_masks[k][keep])
    # The Chamfer sees only points on the grid either way; the cluster registration searches the cut frames, so a
    # cluster near the grid's edge, whose counterparts lie beyond it, registers differently.
    samples = data.load(range(len(data)))
    registered = {}
    for margin, given in ((None, samples), (0.0, samples), (None, [s.loss_frames_within(grid) for s in samples])):
        config = load_config(overrides={"model": {"width_mult": 0.125},
                                        "loss": {"target_margin": margin, "registration_weight": 1.0},
                                        "train": {"batch_size": len(samples), "augment": False,
                                                  "precision": "fp32"}})
        batch = Trainer(config).prepare(given, rng=np.random.default_rng(0))
        registered[margin, given is samples] = batch.loss.registered.numpy()
    np.testing.assert_array_equal(registered[0.0, True], registered[None, False])
    assert np.nansum(np.abs(registered[None, True] - registered[0.0, True])) > 1.0  # [m], over all points
    with pytest.raises(ValueError, match="target_margin"):
        load_config(overrides={"loss": {"target_margin": -1.0}})
    data.close()


def test_symmetric_chamfer_on_crops_keeps_only_targets_inside_the_crop(prepared):
    out, _, _ = prepared
    config = load_config(overrides={"model": {"width_mult": 0.125}, "loss": {"chamfer_form": "symmetric_squared"},
                                    "train": {"batch_size": 2, "crop_cells": 64, "precision": "fp32"}})
    trainer = Trainer(config)
    data = SampleDataset([out / "shards"])
    batch = trainer.prepare(data.load([0, 1]), rng=np.random.default_rng(3))
    grid = config.grid
    for frame in batch.loss.targets.values():
        inside, _ = batch.crop.local_cells(grid_cells(frame.points, grid), frame.batch, grid=grid)
        assert len(frame.points) and bool(inside.all())
    forward = dataclasses.replace(config, loss=dataclasses.replace(config.loss, chamfer_form="forward_l1"))
    kept = Trainer(forward).prepare(data.load([0, 1]), rng=np.random.default_rng(3))
    assert all(len(kept.loss.targets[t].points) > len(batch.loss.targets[t].points) for t in kept.loss.targets)
    data.close()


def grid_cells(points: torch.Tensor, grid: GridConfig) -> torch.Tensor:
    from selfsup_motion_ros.model.inputs import linear_cells

    return linear_cells(points, grid=grid)


def test_ground_truth_on_a_coarser_grid_pools_the_finer_cells(prepared):
    out, config, _ = prepared
    sample = SampleDataset([out / "shards"]).load([0])[0]
    coarse = dataclasses.replace(config.grid, cell_size=0.5)
    fine_d, fine_v, fine_f = sample.gt_grids(config.grid, (1.0,))
    d, v, f = sample.gt_grids(coarse, (1.0,))
    assert d.shape == (1, 128, 128, 2) and v.sum() <= fine_v.sum() <= 4 * v.sum()
    # Hand-check coarse cells: the mean of those valid 2 x 2 finer cells that are of the block's majority kind.
    mixed = 0
    for r, c in np.argwhere(v):
        block = np.s_[2 * r:2 * r + 2, 2 * c:2 * c + 2]
        kinds = fine_f[block][fine_v[block]]
        majority = kinds.sum() * 2 >= len(kinds)
        assert f[r, c] == majority
        np.testing.assert_allclose(d[0, r, c], fine_d[0][block][fine_v[block]][kinds == majority].mean(axis=0),
                                   atol=1e-5)
        mixed += 0 < kinds.sum() < len(kinds)
    assert mixed > 0  # the scene has cells on an object's edge, where the rule matters
    with pytest.raises(ValueError, match="cannot be brought"):
        sample.gt_grids(GridConfig(x_range=(-16.0, 16.0), y_range=(-16.0, 16.0), cell_size=0.5), (1.0,))


def test_loss_probe_measures_the_true_motion_as_error_free_and_zero_flow_as_its_size(prepared):
    from selfsup_motion_ros.training.loss_probe import probe_loss

    out, config, _ = prepared
    data = SampleDataset([out / "shards"])
    samples = data.load([0, len(data) - 1])
    truth = probe_loss(samples, config, start="truth", steps=1, lr=1e-9)
    assert truth["cells"]["static"] > 0 and truth["cells"]["slow"] + truth["cells"]["fast"] > 0
    assert max(v for v in truth["fit"].values() if v == v) < 1e-4  # the truth, barely moved, has no error
    assert truth["zero"]["static"] == 0.0
    moving = [g for g in ("slow", "fast") if truth["cells"][g]]
    assert all(truth["zero"][g] > 0.1 for g in moving)  # zero flow's error there is the motion itself
    with pytest.raises(ValueError, match="start"):
        probe_loss(samples, config, start="half")
    data.close()


def test_network_probe_trains_a_fresh_network_on_the_windows_and_measures_it(prepared):
    from selfsup_motion_ros.training.loss_probe import probe_network

    out, _, _ = prepared
    config = load_config(overrides={"model": {"width_mult": 0.125}, "loss": {"registration_weight": 1.0},
                                    "train": {"batch_size": 2, "crop_cells": 64, "augment": True, "lr": 1e-3,
                                              "precision": "fp32"}})
    data = SampleDataset([out / "shards"])
    samples = data.load([0, len(data) - 1])
    result = probe_network(samples, config, steps=2)
    first, last = result["loss"]
    assert "registration" in first and first != last  # two different crops and rotations were trained on
    assert set(result["fit"]) == set(result["zero"]) == set(result["cells"]) and result["cells"]["static"] > 0
    assert all(v >= 0 for v in result["fit"].values() if v == v) and result["zero"]["static"] == 0.0
    with pytest.raises(ValueError, match="steps >= 1"):
        probe_network(samples, config, steps=0)
    data.close()


def test_a_resumed_run_takes_a_longer_schedule_from_the_command_line(prepared, tmp_path):
    """``train --epochs N`` on a run directory with checkpoints goes on from where it stopped to N epochs (the
    checkpoint's own config said fewer)."""
    import yaml

    from selfsup_motion_ros.cli import main as cli
    from selfsup_motion_ros.training.checkpoint import load_checkpoint

    out, _, _ = prepared
    config = tmp_path / "tiny.yaml"
    config.write_text(yaml.safe_dump({"grid": {"x_range": [-8.0, 8.0], "y_range": [-8.0, 8.0], "cell_size": 0.5},
                                      "model": {"width_mult": 0.125},
                                      "train": {"batch_size": 2, "num_threads": 1, "precision": "fp32"}}))
    run = tmp_path / "run"
    assert cli(["train", "--config", str(config), "--data", str(out), "--out", str(run), "--epochs", "1"]) == 0
    first = load_checkpoint(run / "checkpoints")
    assert cli(["train", "--config", str(config), "--data", str(out), "--out", str(run), "--epochs", "2"]) == 0
    second = load_checkpoint(run / "checkpoints")
    assert (first.epoch, second.epoch) == (1, 2) and second.step == 2 * first.step > 0


def test_a_second_run_reads_the_registrations_the_first_one_stored(prepared, tmp_path, capsys):
    """``train --data`` with the registration term stores each window's registration beside the data set (computed
    by a worker process here) and the next run on the set reads them instead of registering again."""

    import yaml

    from selfsup_motion_ros.cli import main as cli

    out, _, _ = prepared
    data = tmp_path / "data"
    shutil.copytree(out / "shards", data / "shards")
    config = tmp_path / "tiny.yaml"
    config.write_text(yaml.safe_dump({"grid": {"x_range": [-8.0, 8.0], "y_range": [-8.0, 8.0], "cell_size": 0.5},
                                      "model": {"width_mult": 0.125}, "loss": {"registration_weight": 1.0},
                                      "train": {"batch_size": 2, "num_threads": 1, "precision": "fp32", "epochs": 1,
                                                "registration_workers": 1}}))
    windows = len(SampleDataset([data / "shards"]))
    for run, read in (("first", 0), ("second", windows)):
        assert cli(["train", "--config", str(config), "--data", str(data), "--out", str(tmp_path / run)]) == 0
        assert f"cluster registrations of {read} windows read" in capsys.readouterr().out
    assert len(list((data / "registrations").glob("*/*.npz"))) == 2


def test_train_on_a_bag_labels_it_once_into_its_window_file(tmp_path, synthetic_bag):
    """``train BAG``: the bag is labelled into OUT/windows/<bag>/windows.sqlite (by the library, not a second
    command) and reused by the next run instead of labelled again."""
    import yaml

    from selfsup_motion_ros.cli import main as cli
    from selfsup_motion_ros.training.replay_buffer import ReplayBuffer

    config = tmp_path / "small.yaml"
    config.write_text(yaml.safe_dump({"grid": {"x_range": [-16.0, 16.0], "y_range": [-16.0, 16.0]},
                                      "model": {"width_mult": 0.125}, "labels": {"flow": {"dis_preset": "ultrafast"}},
                                      "train": {"batch_size": 1, "precision": "fp32"}}))
    run = tmp_path / "run"
    assert cli(["train", "--config", str(config), str(synthetic_bag), "--out", str(run), "--max-windows", "1"]) == 0
    windows = run / "windows" / synthetic_bag.name / "windows.sqlite"
    buffer = ReplayBuffer(windows, readonly=True)
    try:
        assert len(buffer) >= 1 and buffer.get(buffer.latest_seq()).meta.scene == synthetic_bag.stem
    finally:
        buffer.close()
    stamp = windows.stat().st_mtime_ns
    assert cli(["train", "--config", str(config), str(synthetic_bag), "--out", str(run), "--max-windows", "2"]) == 0
    assert windows.stat().st_mtime_ns == stamp  # reused, not labelled again
