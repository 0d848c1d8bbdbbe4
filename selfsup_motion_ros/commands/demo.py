"""``selfsup-motion demo``: the main job on the embedded default, end to end: a model trained on one rig adapts
online to another.

1. Make (or reuse) a synthetic held-out scene (a seed never trained on) seen by another rig than the one the
   initial checkpoint was trained on (``--preset``, default rig-c), and the same scene seen by that checkpoint's rig.
2. Start from the checkpoint trained offline on other synthetic scenes (shipped in models/, see models/README.md).
3. Launch the online system on the new rig's bag, looping it (player, labeler, trainer, predictor as separate
   processes), and record its outputs: it labels windows, fine-tunes, reviews each candidate on held-back windows
   and hot-reloads those it serves while it publishes BEV motion.
4. Report: frames seen, windows labelled, steps trained, candidates served and rejected, predictor latency, the
   published motion's error along the replay, the initial against the final served checkpoint on the same frames
   (paired bootstrap), and what adapting cost on the old rig.
"""

from __future__ import annotations

import argparse
import json
import shutil
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from selfsup_motion_ros.commands.options import add_preset_option
from selfsup_motion_ros.model.metrics import GROUPS

REPO = Path(__file__).resolve().parents[2]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="runs/demo", help="run directory (emptied first)")
    parser.add_argument("--bag", help="held-out bag, made if missing (default bags/generated/heldout-SEED, "
                                      "with the presets' names appended)")
    parser.add_argument("--seed", type=int, default=101, help="simulator seed of the held-out bag")
    parser.add_argument("--duration", type=float, default=30.0, help="length of the held-out bag [s]")
    parser.add_argument("--init", default=str(REPO / "models" / "cpu-small"),
                        help="offline-trained checkpoint (file, or directory: its newest) to start from")
    parser.add_argument("--launch-file", default=str(REPO / "launch" / "online.launch.yaml"))
    parser.add_argument("--config", help="the shared config of the labeler, trainer and predictor (default: the launch "
                                         "file's config_file)")
    parser.add_argument("--rate", type=float, help="replay rate of the bag (default: the player's parameter, 0.5 on "
                                                   "2 cores)")
    parser.add_argument("--passes", type=int, help="passes of the looped bag (default: the player's parameter)")
    parser.add_argument("--baseline-seconds", type=float, default=10.0,
                        help="bag time replayed first to the predictor alone (with the player), as its latency "
                             "baseline (0 = skip)")
    add_preset_option(parser)
    parser.add_argument("--same-rig", action="store_true",
                        help="replay a scene of the initial checkpoint's own rig (no preset) instead of rig-c, the "
                             "default --preset: adaptation to another rig")
    parser.add_argument("--source-bag", action="append",
                        help="a scene of the initial checkpoint's rig for the forgetting check; repeatable (default "
                             "bags/generated/heldout-SEED and heldout-SEED+1, made if missing: the adaptation bag's "
                             "scene and one the online system never saw, both seen by the old rig)")
    parser.add_argument("--source-fraction", type=float, default=0.0,
                        help="share of each online batch replayed from labelled windows of the initial checkpoint's "
                             "rig (replay.source_fraction; default 0: none; measured in docs/online.md)")
    parser.add_argument("--source-windows", help="those windows (default bags/generated/source-SEED/windows.sqlite "
                                                 "of --source-seed, simulated with the scene mix and labelled if "
                                                 "missing)")
    parser.add_argument("--source-seed", type=int, default=7, help="simulator seed of the source windows' scene (a "
                                                                   "training scene of the initial checkpoint)")


def _simulated(bag: Path, *, seed: int, duration_s: float, presets: list[str]) -> Path:
    """``bag``, simulated first if missing."""
    from selfsup_motion_ros.config import load_config
    from selfsup_motion_ros.data.simulated import simulate_to_bag

    if not bag.exists():
        print(f"[demo] simulating {bag} (seed {seed}, {duration_s:.0f} s, presets {presets or 'none'})")
        simulate_to_bag(load_config(presets=presets), seed=seed, duration_s=duration_s, out=bag)
    return bag


def _source_windows(path: Path, *, seed: int, duration_s: float, config) -> Path:
    """``path``, a window file of scene ``seed`` (the training data set's scene mix) seen and labelled with
    ``config`` (the initial checkpoint's rig), made first if missing."""
    import dataclasses

    from selfsup_motion_ros.data.simulated import simulate_to_bag
    from selfsup_motion_ros.sim.mix import SceneMix, mixed_scene_config
    from selfsup_motion_ros.training.windows_file import WINDOWS_NAME, label_bag_to_file

    if path.exists():
        return path
    if path.name != WINDOWS_NAME:
        raise FileNotFoundError(f"source windows {path} are missing; name an existing window file, or a path "
                                f"ending in {WINDOWS_NAME} to make one")
    bag = path.parent / "bag"
    if not bag.exists():
        print(f"[demo] simulating {bag} (seed {seed}, {duration_s:.0f} s, the scene mix): the old rig's windows")
        mixed = dataclasses.replace(config, sim=mixed_scene_config(config.sim, seed=seed, mix=SceneMix()))
        simulate_to_bag(mixed, seed=seed, duration_s=duration_s, out=bag)
    print(f"[demo] labelling {bag} -> {path}")
    written = label_bag_to_file(bag, config, path.parent)
    if written.path is None:
        raise RuntimeError(f"labelling {bag} gave no window")
    return written.path


def run(args: argparse.Namespace) -> int:
    import yaml

    from selfsup_motion_ros.config import load_config
    from selfsup_motion_ros.core.config import to_dict
    from selfsup_motion_ros.launch_description import read_launch_file
    from selfsup_motion_ros.launcher import launch
    from selfsup_motion_ros.training.checkpoint import load_checkpoint, save_checkpoint

    if args.rate is not None and not args.rate > 0:
        raise ValueError(f"--rate must be > 0, got {args.rate}")
    if args.passes is not None and args.passes < 1:
        raise ValueError(f"--passes must be >= 1, got {args.passes}")
    if args.config and not Path(args.config).is_file():
        raise FileNotFoundError(f"--config {args.config} is not a file")
    for source_bag in args.source_bag or []:
        if not Path(source_bag).is_dir():
            raise FileNotFoundError(f"--source-bag {source_bag} is not a bag directory")
    presets = [] if args.same_rig else (args.preset or ["rig-c"])
    suffix = "".join(f"-{Path(p).stem}" for p in presets)
    out, init = Path(args.out), Path(args.init)
    if not init.exists():
        raise FileNotFoundError(f"initial checkpoint {init} is missing; make it with `make init-checkpoint` "
                                f"(models/README.md)")
    bag = _simulated(Path(args.bag or f"bags/generated/heldout-{args.seed}{suffix}"), seed=args.seed,
                     duration_s=args.duration, presets=presets)
    # Scenes seen by the initial checkpoint's own rig: what adapting to the new one cost there.
    if not presets:
        source_bags = []
    elif args.source_bag:
        source_bags = [(Path(b), "a scene given by --source-bag") for b in args.source_bag]
    else:
        source_bags = [(_simulated(Path(f"bags/generated/heldout-{seed}"), seed=seed, duration_s=args.duration,
                                   presets=[]), what)
                       for seed, what in ((args.seed, "the adaptation bag's scene"),
                                          (args.seed + 1, "a scene the online system never saw"))]
    if out.exists():
        shutil.rmtree(out)
    checkpoints, serving = out / "checkpoints", out / "checkpoints" / "serving"
    # The serving directory starts with the initial weights, so the predictor has a model before the trainer's first
    # candidate; the trainer fine-tunes from them and serves only candidates that score not worse.
    start = load_checkpoint(init)
    save_checkpoint(serving, model_state=start.model_state, config=start.config, step=start.step,
                    epoch=start.epoch, extra={"initialised_from": str(init), "verdict": "start"})
    overrides = {
        "labeler": {"buffer_path": str(out / "replay.sqlite"), "scene": bag.name},
        "trainer": {"buffer_path": str(out / "replay.sqlite"), "checkpoint_dir": str(checkpoints),
                    "serving_dir": str(serving), "init_checkpoint": str(init)},
        "predictor": {"checkpoint": str(serving)},
    }
    launch_file = read_launch_file(args.launch_file, arguments={"bag": str(bag), "record": "true",
                                                                "record_out": str(out / "outputs")})
    config_file = args.config or launch_file.node("predictor").parameters.get("config_file") or None
    if args.config:
        for node in ("labeler", "trainer", "predictor"):
            overrides[node]["config_file"] = args.config
    player = {key: value for key, value in (("rate", args.rate), ("passes", args.passes)) if value is not None}
    if player:
        overrides["bag_player"] = player
    source_config = load_config(config_file)  # the initial checkpoint's rig
    if presets:  # the nodes read one config file: the launch file's with the presets laid over it
        merged = out / "config.yaml"
        adapted = to_dict(load_config(config_file, presets=presets))
        # The old rig's windows: the review's forgetting check (promotion.old_domain_windows), and a share of each
        # batch with --source-fraction (docs/online.md, "The anchor, the judged terms and the forgetting check").
        windows = _source_windows(Path(args.source_windows or f"bags/generated/source-{args.source_seed}/"
                                       f"windows.sqlite"), seed=args.source_seed, duration_s=args.duration,
                                  config=source_config)
        adapted["replay"].update(source_path=str(windows), source_fraction=args.source_fraction)
        merged.write_text(yaml.safe_dump(adapted, sort_keys=False))
        for node in ("labeler", "trainer", "predictor"):
            overrides[node]["config_file"] = str(merged)
    launch_file = launch_file.with_parameters(overrides)
    config = load_config(launch_file.node("predictor").parameters.get("config_file") or None)
    alone_ms = isolated_latency_ms(serving, bag, config, launch_file.node("predictor").parameters)
    print(f"[demo] predictor alone (same model, outputs and threads, nothing else running): p50 {alone_ms:.0f} ms")
    baseline = {}
    if args.baseline_seconds > 0:
        print(f"[demo] the predictor with the player only, first {args.baseline_seconds:.0f} s of the bag: its "
              f"latency baseline")
        baseline = predictor_with_player_only(launch_file, out / "baseline", duration_s=args.baseline_seconds)
    print(f"[demo] launching the online system on {bag}; outputs recorded to {out / 'outputs'}")
    codes = launch(launch_file)
    report = write_report(out, bag=bag, config=config, exit_codes=codes, init=init, alone_ms=alone_ms,
                          baseline=baseline, source_bags=source_bags, source_config=source_config)
    print(report)
    return 0 if all(c in (0, -2, 130) for c in codes.values()) else 1


def isolated_latency_ms(checkpoints: Path, bag: Path, config, settings: dict, *, repeats: int = 8) -> float:
    """p50 of what the predictor's worker does per sweep (``MotionPredictor.predict`` and the output messages,
    with the predictor's settings and threads) on the bag's first evaluable sweep, before the system starts:
    the baseline for the predictor's compute time while labeler and trainer share the machine."""
    import time

    from selfsup_motion_ros.adapters.bev_motion import motion_outputs
    from selfsup_motion_ros.adapters.msg_types import rclpy_message_types
    from selfsup_motion_ros.core.thread_pools import limit_thread_pools
    from selfsup_motion_ros.data.gt_samples import gt_samples
    from selfsup_motion_ros.inference import MotionPredictor, fastest_runtime, path_name
    from selfsup_motion_ros.nodes.settings import PredictorSettings

    s = PredictorSettings(**{k: v for k, v in settings.items() if k in PredictorSettings.__dataclass_fields__})
    limit_thread_pools(s.num_threads)  # as the node's process sets them
    predictor = MotionPredictor.from_checkpoint(checkpoints, settings=s.inference_settings())
    types = rclpy_message_types()
    sample = next(gt_samples(bag, config, progress=False))
    if s.runtime == "auto":  # as the node chooses: timed on the first real input
        predictor, measured = fastest_runtime(predictor, frames=sample.frames)
        print(f"[demo] runtime auto: {measured} ms -> {path_name(predictor.settings)}")
    times = []
    for _ in range(repeats + 1):
        started = time.perf_counter()
        motion = predictor.predict(sample.frames, stamp_ns=sample.stamp_ns, frame_id="base_link")
        motion_outputs(motion, types, horizon_s=s.view_horizon_s, max_speed_mps=s.max_speed_mps,
                       min_speed_mps=s.min_speed_mps, arrow_stride=s.arrow_stride)
        times.append(time.perf_counter() - started)
    return float(np.median(times[1:]) * 1e3)


def predictor_with_player_only(launch_file, out: Path, *, duration_s: float) -> dict[str, str]:
    """The predictor's last diagnostics after the player replayed the first ``duration_s`` of the bag to it alone,
    once (no labeler, no trainer): the same node, settings and replay rate as in the full system."""
    from selfsup_motion_ros.launcher import launch

    alone = launch_file.only(("bag_player", "predictor", "recorder")).with_parameters({
        "bag_player": {"duration": float(duration_s), "loop": False}, "recorder": {"out": str(out)}})
    launch(alone)
    return _last_health(out).get("selfsup_motion/predictor", {})


def _last_health(recorded: Path) -> dict[str, dict[str, str]]:
    from selfsup_motion_ros.adapters.diagnostics import diagnostic_array_to_health
    from selfsup_motion_ros.data.bag import BagReader

    latest: dict[str, dict[str, str]] = {}
    with BagReader(recorded) as reader:
        for _, _, msg in reader.raw_messages(["/diagnostics"]):
            for health in diagnostic_array_to_health(msg)[1]:
                latest[health.name] = health.values
    return latest


def _ms(value: str | None) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        return float("nan")


def _ratio(value: str | None, baseline_ms: float) -> str:
    ratio = _ms(value) / baseline_ms if baseline_ms else float("nan")
    return f"{ratio:.2f}" if np.isfinite(ratio) else "n/a"


def _change(before: dict[str, float], after: dict[str, float], group: str, *, sign: int = 1) -> str:
    """The relative change of ``group``'s mean 1.0 s error from ``before`` to ``after`` (positive: worse), or with
    ``sign`` -1 the reduction (positive: better)."""
    b, a = before[f"{group}/mean_1.0s"], after[f"{group}/mean_1.0s"]
    return f"{sign * (a - b) / b:+.1%}" if b > 0 else "n/a"


def write_report(out: Path, *, bag: Path, config, exit_codes: dict[str, int], init: Path, alone_ms: float,
                 baseline: dict[str, str], source_bags: Sequence[tuple[Path, str]] = (), source_config=None) -> str:
    """OUT/report.md (+ report.json, pictures) from the recorded outputs; returns the markdown. With
    ``source_bags`` ((bag, what it is) of scenes of the rig the initial checkpoint was trained on, read with
    ``source_config``) the initial and the final served checkpoint are also compared there: what adaptation cost on
    the old rig, against a bound of 10 % worse in each group.
    """
    from selfsup_motion_ros.core.types import NS_PER_S
    from selfsup_motion_ros.data.gt_samples import gt_samples
    from selfsup_motion_ros.evaluation.pictures import flow_comparison, replay_error_chart
    from selfsup_motion_ros.evaluation.protocol import (checkpoint_metrics, comparison_lines, evaluate_published,
                                                        metrics_table)
    from selfsup_motion_ros.inference import MotionPredictor
    from selfsup_motion_ros.model.builder import zero_flow_model

    recorded = out / "outputs"
    health = _last_health(recorded)
    along = evaluate_published(bag, recorded, config, parts=3)
    pred, lab, trn = (health.get(f"selfsup_motion/{n}", {}) for n in ("predictor", "labeler", "trainer"))
    facts = {
        "bag": str(bag), "initial_checkpoint": str(init),
        "sweeps_seen_by_predictor": pred.get("sweeps"), "predictions_published": pred.get("predictions"),
        "predictor_latency_p50_ms": pred.get("latency_p50_ms"), "predictor_latency_p95_ms": pred.get("latency_p95_ms"),
        "predictor_compute_p50_ms": pred.get("compute_p50_ms"), "predictor_compute_p95_ms": pred.get("compute_p95_ms"),
        "predictor_pose_wait_p50_ms": pred.get("pose_wait_p50_ms"),
        "player_only_latency_p50_ms": baseline.get("latency_p50_ms"),
        "player_only_compute_p50_ms": baseline.get("compute_p50_ms"),
        "player_only_pose_wait_p50_ms": baseline.get("pose_wait_p50_ms"),
        "latency_ratio_p50_vs_player_only": _ratio(pred.get("latency_p50_ms"), _ms(baseline.get("latency_p50_ms"))),
        "compute_ratio_p50_vs_player_only": _ratio(pred.get("compute_p50_ms"), _ms(baseline.get("compute_p50_ms"))),
        "inference_alone_p50_ms": f"{alone_ms:.1f}",
        "compute_ratio_p50_vs_alone": _ratio(pred.get("compute_p50_ms"), alone_ms),
        "model_reloads": pred.get("reloads"), "final_model": pred.get("model_version"),
        "windows_labelled": lab.get("windows_labelled"), "windows_skipped": lab.get("windows_skipped"),
        "steps_trained": trn.get("steps"), "old_rig_windows_replayed": trn.get("source_windows"),
        "steps_skipped": {k: v for k, v in trn.items() if k.startswith("skipped.")},
        "trainer_step_rate_hz": trn.get("step_rate_hz"),
        "candidates_reviewed": {k.removeprefix("promotion."): trn.get(k) for k in (
            "promotion.accepted", "promotion.rejected", "promotion.rolled_back", "promotion.waiting",
            "promotion.learner_resets", "promotion.old_domain_rejections")},
        "final_served_checkpoint": trn.get("serving_checkpoint"),
        "exit_codes": exit_codes,
    }
    samples = list(gt_samples(bag, config, progress=False))
    initial = MotionPredictor.from_checkpoint(init)
    final = MotionPredictor.from_checkpoint(out / "checkpoints" / "serving")  # what the topics carried last
    zero = MotionPredictor(zero_flow_model(final.config.model, final.config.grid), config=final.config,
                           checkpoint_id="zero-flow")
    rule = config.eval.static_rule
    accumulated = {
        "initial model (offline, every 0.5 s)": checkpoint_metrics(initial, samples, static_rule=rule),
        "final served model (offline, same frames)": checkpoint_metrics(final, samples, static_rule=rule),
        "zero flow (same frames)": checkpoint_metrics(zero, samples, static_rule=rule),
    }
    same_frames = {name: m.compute() for name, m in accumulated.items()}
    replay_error_chart(out / "replay.png", along, zero_flow=same_frames["zero flow (same frames)"])
    # What the published grid shows, beside the truth: the final model on the bag's middle sample.
    middle = samples[len(samples) // 2]
    at_1s = list(final.config.model.horizons_s).index(1.0)
    flow_comparison(out / "flow.png", pred=final.predict(middle.frames, stamp_ns=middle.stamp_ns,
                                                          frame_id="base_link").displacement[at_1s],
                    gt=middle.displacement[list(middle.horizons_s).index(1.0)], occupied=middle.non_empty,
                    valid=middle.valid, grid=final.config.grid,
                    title=f"final model {final.checkpoint_id}: sweep at {middle.stamp_ns / NS_PER_S:.2f} s")
    first, last = (same_frames[k] for k in ("initial model (offline, every 0.5 s)",
                                              "final served model (offline, same frames)"))
    facts.update({f"{g}_error_reduction_initial_to_final": _change(first, last, g, sign=-1) for g in ("slow", "fast")})
    lines = ["# Online demo report", "", "| fact | value |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in facts.items()]
    lines += ["", "Published BEV motion against the bag's ground truth along the replay (L2 error [m] at 1.0 s; "
              "every sweep the predictor published for):", "", metrics_table(along, horizon_s=1.0), "",
              "![error along the replay](replay.png)", "",
              "The initial and the final served checkpoint on the same frames of the bag, and zero flow "
              "(a change is a reduction of the mean error when positive):", "",
              metrics_table(same_frames, horizon_s=1.0), "", "![final model against the ground truth](flow.png)", ""]
    lines += comparison_lines(accumulated)
    report = {"facts": facts, "along_the_replay": along, "same_frames": same_frames}
    report["old_rig"] = []
    for source_bag, what in source_bags:
        source_samples = list(gt_samples(source_bag, source_config, progress=False))
        kept = {"initial model on the old rig": checkpoint_metrics(initial, source_samples, static_rule=rule),
                "final served model on the old rig": checkpoint_metrics(final, source_samples, static_rule=rule)}
        old_rig = {name: m.compute() for name, m in kept.items()}
        change = {g: _change(*old_rig.values(), g) for g in GROUPS}
        report["old_rig"].append({"bag": str(source_bag), "change_of_mean": change, **old_rig})
        lines += ["", f"What adapting cost on the rig the initial checkpoint was trained on ({source_bag}: "
                      f"{what}, seen by that rig):", "", metrics_table(old_rig, horizon_s=1.0), "",
                  "Change of the mean error, final against initial (the bound: at most +10 % in each group): "
                  + ", ".join(f"{g} {c}" for g, c in change.items()), ""]
        lines += comparison_lines(kept)
    (out / "report.json").write_text(json.dumps(report, indent=2))
    text = "\n".join(lines) + "\n"
    (out / "report.md").write_text(text)
    return text
