"""``selfsup-motion demo``: the main job on the embedded default, end to end.

1. Make (or reuse) a synthetic held-out bag (a seed never used for training).
2. Start from a checkpoint trained offline on other synthetic scenes (shipped in models/, see models/README.md).
3. Launch the online system on the bag (player, labeler, trainer, predictor as separate processes) and record its
   outputs: it labels windows, fine-tunes and hot-reloads while it publishes BEV motion.
4. Report: frames seen, windows labelled, steps trained, predictor latency, and the evaluation of the published
   motion in the first and the last third of the replay, with pictures.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="runs/demo", help="run directory (emptied first)")
    parser.add_argument("--bag", default="bags/generated/heldout-101", help="held-out bag (made if missing)")
    parser.add_argument("--seed", type=int, default=101, help="simulator seed of the held-out bag")
    parser.add_argument("--duration", type=float, default=30.0, help="length of the held-out bag [s]")
    parser.add_argument("--init", default=str(REPO / "models" / "cpu-small"),
                        help="offline-trained checkpoint (file, or directory: its newest) to start from")
    parser.add_argument("--launch-file", default=str(REPO / "config" / "online.yaml"))
    parser.add_argument("--baseline-seconds", type=float, default=10.0,
                        help="bag time replayed first to the predictor alone (with the player), as its latency "
                             "baseline (0 = skip)")


def run(args: argparse.Namespace) -> int:
    from selfsup_motion_ros.cli import main as cli
    from selfsup_motion_ros.core.config import load_config
    from selfsup_motion_ros.launcher import launch, read_launch_file
    from selfsup_motion_ros.training.checkpoint import load_checkpoint, save_checkpoint

    out, bag, init = Path(args.out), Path(args.bag), Path(args.init)
    if not init.exists():
        raise FileNotFoundError(f"initial checkpoint {init} is missing; make it with `make init-checkpoint` "
                                f"(models/README.md)")
    if not bag.exists():
        print(f"[demo] simulating the held-out bag {bag} (seed {args.seed}, {args.duration:.0f} s)")
        if cli(["simulate", "--seed", str(args.seed), "--duration", str(args.duration), "--out", str(bag)]):
            raise ValueError(f"simulating {bag} failed")
    if out.exists():
        shutil.rmtree(out)
    checkpoints, serving = out / "checkpoints", out / "checkpoints" / "serving"
    # The serving directory starts with the initial weights, so the predictor has a model before the trainer's first
    # candidate; the trainer fine-tunes from them and serves only candidates that score not worse.
    start = load_checkpoint(init)
    save_checkpoint(serving, model_state=start.model_state, config=start.config, step=start.step,
                    epoch=start.epoch, extra={"initialised_from": str(init), "verdict": "start"})
    launch_file = read_launch_file(args.launch_file, overrides={
        "player": {"bag": str(bag)},
        "labeler": {"buffer_path": str(out / "replay.sqlite"), "scene": bag.name},
        "trainer": {"buffer_path": str(out / "replay.sqlite"), "checkpoint_dir": str(checkpoints),
                    "serving_dir": str(serving), "init_checkpoint": str(init)},
        "predictor": {"checkpoint": str(serving)},
    })
    config = load_config(launch_file.node_parameters["predictor"].get("config_file") or None)
    alone_ms = isolated_latency_ms(serving, bag, config, launch_file.node_parameters["predictor"])
    print(f"[demo] predictor alone (same model, outputs and threads, nothing else running): p50 {alone_ms:.0f} ms")
    baseline = {}
    if args.baseline_seconds > 0:
        print(f"[demo] the predictor with the player only, first {args.baseline_seconds:.0f} s of the bag: its "
              f"latency baseline")
        baseline = predictor_with_player_only(launch_file, out / "baseline", duration_s=args.baseline_seconds)
    print(f"[demo] launching the online system on {bag}; outputs recorded to {out / 'outputs'}")
    codes = launch(launch_file, record=str(out / "outputs"))
    report = write_report(out, bag=bag, config=config, exit_codes=codes, init=init, alone_ms=alone_ms,
                          baseline=baseline)
    print(report)
    return 0 if all(c in (0, -2, 130) for c in codes.values()) else 1


def isolated_latency_ms(checkpoints: Path, bag: Path, config, settings: dict, *, repeats: int = 8) -> float:
    """p50 of what the predictor's worker does per sweep (``MotionPredictor.predict`` and the output messages,
    with the predictor's settings and threads) on the bag's first evaluable sweep, before the system starts:
    the baseline for the predictor's compute time while labeler and trainer share the machine."""
    import time

    import torch

    from selfsup_motion_ros.adapters.bev_motion import motion_outputs
    from selfsup_motion_ros.adapters.msg_types import rclpy_message_types
    from selfsup_motion_ros.evaluation import gt_samples
    from selfsup_motion_ros.inference import MotionPredictor
    from selfsup_motion_ros.nodes.settings import PredictorSettings

    s = PredictorSettings(**{k: v for k, v in settings.items() if k in PredictorSettings.__dataclass_fields__})
    torch.set_num_threads(s.num_threads)
    predictor = MotionPredictor.from_checkpoint(checkpoints)
    types = rclpy_message_types()
    sample = next(gt_samples(bag, config, progress=False))
    times = []
    for _ in range(repeats + 1):
        started = time.perf_counter()
        motion = predictor.predict(sample.frames, stamp_ns=sample.stamp_ns, frame_id="base_link")
        motion_outputs(motion, types, horizon_s=s.view_horizon_s, max_speed_mps=s.max_speed_mps,
                       min_speed_mps=s.min_speed_mps, arrow_stride=s.arrow_stride)
        times.append(time.perf_counter() - started)
    return float(np.median(times[1:]) * 1e3)


def predictor_with_player_only(launch_file, out: Path, *, duration_s: float) -> dict[str, str]:
    """The predictor's last diagnostics after the player replayed the first ``duration_s`` of the bag to it alone
    (no labeler, no trainer): the same node, settings and replay rate as in the full system."""
    import dataclasses

    from selfsup_motion_ros.launcher import launch

    params = launch_file.node_parameters
    alone = dataclasses.replace(
        launch_file, launch=dataclasses.replace(launch_file.launch, processes=("player", "predictor")),
        node_parameters={**params, "player": {**params.get("player", {}), "duration": float(duration_s)}})
    launch(alone, record=str(out))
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


def write_report(out: Path, *, bag: Path, config, exit_codes: dict[str, int], init: Path, alone_ms: float,
                 baseline: dict[str, str]) -> str:
    """OUT/report.md (+ report.json, pictures) from the recorded outputs; returns the markdown."""
    from selfsup_motion_ros.evaluation import (checkpoint_metrics, comparison_lines, evaluate_published, gt_samples,
                                               metrics_table)
    from selfsup_motion_ros.inference import MotionPredictor
    from selfsup_motion_ros.eval_pictures import flow_comparison, thirds_chart
    from selfsup_motion_ros.model.builder import zero_flow_model

    recorded = out / "outputs"
    health = _last_health(recorded)
    thirds = evaluate_published(bag, recorded, config, parts=3)
    names = ["first third", "middle third", "last third"]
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
        "steps_trained": trn.get("steps"), "steps_skipped": {k: v for k, v in trn.items() if k.startswith("skipped.")},
        "candidates_reviewed": {k.removeprefix("promotion."): trn.get(k) for k in (
            "promotion.accepted", "promotion.rejected", "promotion.rolled_back", "promotion.waiting",
            "promotion.learner_resets")},
        "final_served_checkpoint": trn.get("serving_checkpoint"),
        "exit_codes": exit_codes,
    }
    thirds_chart(out / "thirds.png", dict(zip(names, thirds)))
    # The thirds differ in what the scene holds; the same frames through the first and the last model do not.
    samples = list(gt_samples(bag, config, progress=False))
    final = MotionPredictor.from_checkpoint(out / "checkpoints" / "serving")  # what the topics carried last
    zero = MotionPredictor(zero_flow_model(final.config.model, final.config.grid), config=final.config,
                           checkpoint_id="zero-flow")
    accumulated = {
        "initial model (offline, every 0.5 s)": checkpoint_metrics(MotionPredictor.from_checkpoint(init), samples,
                                                                   static_rule=config.eval.static_rule),
        "final served model (offline, same frames)": checkpoint_metrics(final, samples, static_rule=config.eval.static_rule),
        "zero flow (same frames)": checkpoint_metrics(zero, samples, static_rule=config.eval.static_rule),
    }
    # What the published grid shows, beside the truth: the final model on the bag's middle sample.
    middle = samples[len(samples) // 2]
    at_1s = list(final.config.model.horizons_s).index(1.0)
    flow_comparison(out / "flow.png", pred=final.predict(middle.frames, stamp_ns=middle.stamp_ns,
                                                          frame_id="base_link").displacement[at_1s],
                    gt=middle.displacement[list(middle.horizons_s).index(1.0)], occupied=middle.non_empty,
                    valid=middle.valid, grid=final.config.grid,
                    title=f"final model {final.checkpoint_id}: sweep at {middle.stamp_ns / 1e9:.2f} s")
    same_frames = {name: m.compute() for name, m in accumulated.items()}
    (out / "report.json").write_text(json.dumps({"facts": facts, "thirds": dict(zip(names, thirds)),
                                                 "same_frames": same_frames}, indent=2))
    lines = ["# Online demo report", "", "| fact | value |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in facts.items()]
    lines += ["", "Published BEV motion against the bag's ground truth (L2 error [m] at 1.0 s):", "",
              metrics_table(dict(zip(names, thirds)), horizon_s=1.0), "", "![error by third](thirds.png)", "",
              "The thirds hold different parts of the scene; the initial and the final checkpoint on the same "
              "frames of the bag, and zero flow:", "", metrics_table(same_frames, horizon_s=1.0), "",
              "![final model against the ground truth](flow.png)", ""]
    lines += comparison_lines(accumulated)
    text = "\n".join(lines) + "\n"
    (out / "report.md").write_text(text)
    return text
