"""MotionNet's evaluation protocol on bags: the ground-truth samples of a bag (``data.gt_samples``), predictions
through the one inference path, errors per static / slow / fast group (``model.metrics``), and the evaluation of
published (recorded) outputs.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Sequence
from itertools import islice
from pathlib import Path
from typing import Any

import numpy as np

from selfsup_motion_ros.config import Config
from selfsup_motion_ros.core.bev_motion import BevMotion
from selfsup_motion_ros.core.types import NS_PER_S
from selfsup_motion_ros.data.bag import BagReader
from selfsup_motion_ros.data.gt_samples import GtSample, gt_samples
from selfsup_motion_ros.inference import InferenceSettings, MotionPredictor
from selfsup_motion_ros.model.metrics import GROUPS, MotionMetrics, compare_verdict


def accumulate(predict: Callable[[GtSample], np.ndarray], samples: Sequence[GtSample] | Iterator[GtSample], *,
               horizons_s: Sequence[float], static_rule: str = "all_steps") -> MotionMetrics:
    """The accumulated metrics (per-frame errors kept, for paired tests) of a predictor over samples."""
    metrics = MotionMetrics(static_rule=static_rule)
    for sample in samples:
        pred = np.moveaxis(predict(sample), -1, 1)  # (K, 2, H, W)
        metrics.update(pred=pred, pred_horizons_s=horizons_s, gt=np.moveaxis(sample.displacement, -1, 1),
                       gt_horizons_s=sample.horizons_s, occupied=sample.non_empty, valid=sample.valid,
                       stamp_ns=sample.stamp_ns)
    return metrics


def evaluate(predict: Callable[[GtSample], np.ndarray], samples: Sequence[GtSample] | Iterator[GtSample], *,
             horizons_s: Sequence[float], static_rule: str = "all_steps") -> dict[str, float]:
    """Metrics of a predictor over samples; ``predict`` returns (K, H, W, 2) displacement at ``horizons_s``."""
    return accumulate(predict, samples, horizons_s=horizons_s, static_rule=static_rule).compute()


def checkpoint_metrics(predictor: MotionPredictor, samples, *, static_rule: str) -> MotionMetrics:
    """Accumulated metrics of a checkpoint's predictions (``MotionPredictor.predict``, as the predictor node)."""
    def predict(sample: GtSample) -> np.ndarray:
        return predictor.predict(sample.frames, stamp_ns=sample.stamp_ns, frame_id="base_link").displacement

    return accumulate(predict, samples, horizons_s=predictor.config.model.horizons_s, static_rule=static_rule)


def evaluate_checkpoint(predictor: MotionPredictor, samples, *, static_rule: str) -> dict[str, float]:
    """Metrics of a checkpoint's predictions (``MotionPredictor.predict``, exactly as the predictor node)."""
    return checkpoint_metrics(predictor, samples, static_rule=static_rule).compute()


def comparison_lines(named: dict[str, MotionMetrics], *, horizon_s: float = 1.0) -> list[str]:
    """Markdown lines comparing every checkpoint with the first on the same frames, per group: better or worse only
    when the bootstrap 95% interval of the paired per-frame difference of mean errors excludes zero."""
    (base_name, base), *others = named.items()
    lines = []
    for name, metrics in others:
        if metrics.stamps != base.stamps:
            raise ValueError(f"{name} and {base_name} were evaluated on different frames; no paired comparison")
        for group in GROUPS:
            verdict, (mean, low, high, n) = compare_verdict(base.frame_means(group, horizon_s),
                                                            metrics.frame_means(group, horizon_s))
            if n >= 2:
                lines.append(f"- {group}: {name} vs {base_name}: {verdict} (paired per-frame difference of the mean "
                             f"error {mean:+.3f} m, 95% bootstrap interval [{low:+.3f}, {high:+.3f}] m, {n} frames)")
    return lines


def metrics_table(rows: dict[str, dict[str, float]], *, horizon_s: float = 1.0) -> str:
    """Markdown table: one row per named result, mean / median error [m] per group at ``horizon_s``."""
    head = "| method | " + " | ".join(f"{g} mean | {g} median" for g in GROUPS) + " | frames |"
    rule = "|" + "---|" * (2 * len(GROUPS) + 2)
    lines = [head, rule]
    for name, m in rows.items():
        cells = []
        for g in GROUPS:
            cells += [f"{m[f'{g}/mean_{horizon_s:.1f}s']:.4f}", f"{m[f'{g}/median_{horizon_s:.1f}s']:.4f}"]
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {int(m['frames'])} |")
    return "\n".join(lines)


class SpeedBins:
    """Mean 1.0 s error per ground-truth speed bin over the evaluated (non-empty, valid, inner) cells."""

    def __init__(self, *, max_speed_mps: float = 20.0, bin_mps: float = 1.0) -> None:
        self.edges = np.arange(0.0, max_speed_mps + bin_mps, bin_mps)
        self._sum = np.zeros(len(self.edges) - 1)
        self._count = np.zeros(len(self.edges) - 1)

    def update(self, *, pred_1s: np.ndarray, sample: GtSample) -> None:
        """pred_1s: (H, W, 2) predicted 1.0 s displacement [m]."""
        from selfsup_motion_ros.model.metrics import evaluated_cells

        gt_1s = sample.displacement[list(sample.horizons_s).index(1.0)]
        cells = evaluated_cells(sample.non_empty, sample.valid)
        speed = np.linalg.norm(gt_1s[cells], axis=-1)
        error = np.linalg.norm(pred_1s[cells] - gt_1s[cells], axis=-1)
        which = np.digitize(speed, self.edges) - 1
        inside = (which >= 0) & (which < len(self._sum))
        np.add.at(self._sum, which[inside], error[inside])
        np.add.at(self._count, which[inside], 1)

    def curve(self) -> tuple[np.ndarray, np.ndarray]:
        """(bin centres [m/s], mean error [m]; NaN where a bin is empty)."""
        centres = (self.edges[:-1] + self.edges[1:]) / 2
        with np.errstate(invalid="ignore", divide="ignore"):
            return centres, np.where(self._count > 0, self._sum / self._count, np.nan)


def published_passes(recorded_bag: str | Path, *, topic: str = "/motion/bev_flow") -> list[dict[int, BevMotion]]:
    """The BevMotions the predictor published, input-sweep stamp -> motion, one mapping per pass of the replay in
    recording order (a looping bag starts a new pass where the stamps go back)."""
    from selfsup_motion_ros.adapters.bev_motion import flow_grid_to_bev_motion

    with BagReader(recorded_bag) as reader:
        if topic not in reader.summary():
            raise ValueError(f"{recorded_bag} has no {topic}; was the predictor running and recorded?")
        return split_passes((m.stamp_ns, m) for m in (flow_grid_to_bev_motion(raw)
                                                      for _, _, raw in reader.raw_messages([topic])))


def split_passes(stamped: Iterable[tuple[int, Any]]) -> list[dict[int, Any]]:
    """(stamp [ns], item) pairs in arrival order -> one stamp -> item mapping per pass: a pass ends where the stamps
    go back (a looping replay). Always at least one (maybe empty) mapping."""
    passes: list[dict[int, Any]] = [{}]
    last = None
    for stamp, item in stamped:
        if last is not None and stamp < last:
            passes.append({})
        passes[-1][stamp], last = item, stamp
    return passes


def evaluate_published(bag: str | Path, recorded_bag: str | Path, config: Config, *, parts: int = 3,
                       progress: bool = True) -> dict[str, dict[str, float]]:
    """Metrics of the published BevFlowGrids against the bag's ground truth along the replay, to show whether the
    published motion got better while learning: per pass of a looping replay (``pass 1``, ``pass 2``, ...), or,
    for a single pass, in ``parts`` consecutive parts of it (``part 1 of 3``, ...)."""
    passes = published_passes(recorded_bag)
    if not passes[0]:
        raise ValueError(f"{recorded_bag} holds no published motion")
    if len(passes) > 1:
        segments = {f"pass {i + 1}": p for i, p in enumerate(passes)}
    else:
        stamps = sorted(passes[0])
        bounds = np.linspace(stamps[0], stamps[-1] + 1, parts + 1)
        which = np.searchsorted(bounds, stamps, side="right") - 1
        segments = {f"part {k + 1} of {parts}": {s: passes[0][s] for s, w in zip(stamps, which) if w == k}
                    for k in range(parts)}
    dense = Config(**{**{f: getattr(config, f) for f in config.__dataclass_fields__},
                      "eval": type(config.eval)(every_s=1e-3, static_rule=config.eval.static_rule,
                                                slop_s=config.eval.slop_s,
                                                box_tolerance_s=config.eval.box_tolerance_s)})
    metrics = {name: MotionMetrics(static_rule=config.eval.static_rule) for name in segments}
    for sample in gt_samples(bag, dense, progress=progress):
        for name, published in segments.items():
            motion = published.get(sample.stamp_ns)
            if motion is not None:
                metrics[name].update(pred=np.moveaxis(motion.displacement, -1, 1), pred_horizons_s=motion.horizons_s,
                                     gt=np.moveaxis(sample.displacement, -1, 1), gt_horizons_s=sample.horizons_s,
                                     occupied=sample.non_empty, valid=sample.valid, stamp_ns=sample.stamp_ns)
    return {name: m.compute() for name, m in metrics.items()}


def evaluate_bags(checkpoints: dict[str, str | Path], bags: Sequence[str | Path], *, out: Path, bag_config: Config,
                  bag_topics: bool = False, pictures: int = 3, settings: InferenceSettings | None = None,
                  model_overrides: dict | None = None, calibration_bag: str | Path | None = None,
                  calibration_sweeps: int = 16) -> str:
    """MotionNet's protocol for each named checkpoint on the bags' ground-truth sweeps: ``out/metrics.json``,
    ``out/metrics.md`` (static / slow / fast mean and median at 1.0 s and 0.5 s; paired comparisons against the
    first checkpoint where all saw the same frames), flow pictures of ``pictures`` frames and the error by speed.
    Returns the markdown tables.

    ``bag_config`` gives the ``eval`` section and, with ``bag_topics``, the bags' topic names (another rig's); grid
    and model come from each checkpoint, with ``model_overrides`` laid over its config (inference-time keys such as
    ``model.state_threshold``). An int8 ``settings`` is calibrated on the inputs of the first ``calibration_sweeps``
    evaluable sweeps of ``calibration_bag``.

    Raises:
        ValueError: no evaluable sweep in the bags (ground truth, poses and 1 s of history are needed).
    """
    import json

    from selfsup_motion_ros.config import load_config
    from selfsup_motion_ros.core.config import to_dict
    from selfsup_motion_ros.evaluation.pictures import error_by_speed, flow_comparison

    bag_sections = {"eval": to_dict(bag_config.eval), **({"topics": to_dict(bag_config.topics)} if bag_topics else {})}
    out.mkdir(parents=True, exist_ok=True)
    samples_by_input: dict[tuple, list] = {}
    results, curves, accumulated = {}, {}, {}
    settings = settings or InferenceSettings()
    int8 = settings.precision == "int8"
    if int8 and calibration_bag is None:
        raise ValueError("int8 evaluation needs a calibration bag (eval --calibration BAG)")
    for name, checkpoint in checkpoints.items():
        predictor = MotionPredictor.from_checkpoint(checkpoint, settings=InferenceSettings() if int8 else settings,
                                                    overrides=model_overrides)
        config = load_config(overrides={**to_dict(predictor.config), **bag_sections})
        if int8:
            frames = [s.frames for s in islice(gt_samples(calibration_bag, config, progress=False), calibration_sweeps)]
            predictor = predictor.with_settings(settings, calibration=frames)
        key = (config.model.input_offsets_s, config.grid)
        if key not in samples_by_input:
            skipped: Counter[str] = Counter()
            samples_by_input[key] = [s for bag in bags for s in gt_samples(bag, config, skipped=skipped)]
            if skipped:
                print(f"sweeps passed over: {dict(skipped)}")
        samples = samples_by_input[key]
        if not samples:
            raise ValueError(f"no evaluable sweeps in {list(map(str, bags))} (ground truth, poses and 1 s of history "
                             f"needed)")
        metrics = MotionMetrics(static_rule=config.eval.static_rule)
        bins = SpeedBins()
        horizons = predictor.config.model.horizons_s
        at_1s = list(horizons).index(1.0)
        picture_every = max(1, len(samples) // max(pictures, 1))
        for i, sample in enumerate(samples):
            pred = predictor.predict(sample.frames, stamp_ns=sample.stamp_ns, frame_id="base_link").displacement
            metrics.update(pred=np.moveaxis(pred, -1, 1), pred_horizons_s=horizons,
                           gt=np.moveaxis(sample.displacement, -1, 1), gt_horizons_s=sample.horizons_s,
                           occupied=sample.non_empty, valid=sample.valid, stamp_ns=sample.stamp_ns)
            bins.update(pred_1s=pred[at_1s], sample=sample)
            if pictures and i % picture_every == 0 and i // picture_every < pictures:
                flow_comparison(out / f"flow_{name}_{i // picture_every}.png", pred=pred[at_1s],
                                gt=sample.displacement[list(sample.horizons_s).index(1.0)],
                                occupied=sample.non_empty, valid=sample.valid, grid=config.grid,
                                title=f"{name}: sweep at {sample.stamp_ns / NS_PER_S:.2f} s "
                                      f"({predictor.checkpoint_id})")
        results[name] = {"checkpoint": predictor.checkpoint_id, **metrics.compute()}
        accumulated[name] = metrics
        curves[name] = bins.curve()
        print(f"{name}: {metrics.frames} frames evaluated")
    (out / "metrics.json").write_text(json.dumps(results, indent=2))
    table = "\n\n".join(f"At {h:.1f} s (L2 error [m]):\n\n" + metrics_table(results, horizon_s=h) for h in (1.0, 0.5))
    if len(accumulated) > 1:
        keys = {tuple(m.stamps) for m in accumulated.values()}
        if len(keys) == 1:  # paired only where every checkpoint saw the same frames (same input offsets and grid)
            table += ("\n\nAgainst the first checkpoint, on the same frames (1.0 s):\n\n"
                      + "\n".join(comparison_lines(accumulated)))
    (out / "metrics.md").write_text(f"# Evaluation on {', '.join(Path(b).name for b in bags)}\n\n{table}\n")
    error_by_speed(out / "error_by_speed.png", curves, title="error by ground-truth speed")
    return table
