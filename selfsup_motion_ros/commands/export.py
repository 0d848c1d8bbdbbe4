"""``selfsup-motion export CKPT --out DIR``: the network as ONNX (OUT/motion.onnx) with OUT/motion.json.

The graph's contract is in docs/onnx.md. ``--check BAG`` runs the written file in a plain ONNX Runtime session on
that bag's sweeps and prints the largest displacement difference from the torch predictor.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("checkpoint", metavar="CKPT", help="a checkpoint file or run checkpoint directory (newest)")
    parser.add_argument("--out", required=True, help="output directory")
    parser.add_argument("--check", metavar="BAG", help="compare ONNX Runtime with torch on this bag's sweeps")
    parser.add_argument("--check-sweeps", type=int, default=8, metavar="N", help="sweeps compared (default 8)")


def run(args: argparse.Namespace) -> int:
    from selfsup_motion_ros.inference import MotionPredictor
    from selfsup_motion_ros.model.onnx_export import export_onnx

    from selfsup_motion_ros.core.config import to_dict

    predictor = MotionPredictor.from_checkpoint(args.checkpoint)
    model, config = predictor.trained_model, predictor.config
    share = config.model.ground_still_share
    graph, meta = export_onnx(model, args.out, checkpoint_id=predictor.checkpoint_id,
                              input_offsets_s=predictor.input_offsets_s,
                              ground_still={"share": share, "ground": to_dict(config.labels.ground)} if share else None)
    print(f"wrote {graph} ({graph.stat().st_size / 1e6:.1f} MB) and {meta}")
    if args.check:
        worst, sweeps = parity(graph, predictor, Path(args.check), sweeps=args.check_sweeps)
        print(f"ONNX Runtime vs torch on {sweeps} sweeps of {args.check}: largest displacement difference "
              f"{worst:.2e} m")
    return 0


def parity(graph: Path, predictor, bag: Path, *, sweeps: int) -> tuple[float, int]:
    """Largest |ONNX Runtime - torch| displacement [m] over up to ``sweeps`` sweeps of ``bag`` (with 1 s of history)."""
    from itertools import islice

    import numpy as np
    import onnxruntime

    from selfsup_motion_ros.data.gt_samples import gt_samples
    from selfsup_motion_ros.model.inputs import pack_sweeps
    from selfsup_motion_ros.model.onnx_export import graph_inputs

    options = onnxruntime.SessionOptions()
    options.log_severity_level = 3  # the exporter's scatter leaves a benign shape-merge warning
    session = onnxruntime.InferenceSession(str(graph), options, providers=["CPUExecutionProvider"])
    samples = list(islice(gt_samples(str(bag), predictor.config), sweeps))
    if not samples:
        raise ValueError(f"{bag}: no sweep with the model's input history to compare on")
    worst = 0.0
    for sample in samples:
        expected = predictor.predict(sample.frames, stamp_ns=sample.stamp_ns, frame_id="base_link").displacement
        got = session.run(None, graph_inputs(predictor.trained_model, *pack_sweeps([sample.frames])))[0][0]
        got = predictor.hold_ground_still(np.moveaxis(got, 1, -1), sample.frames[-1])  # the step after the graph
        worst = max(worst, float(np.abs(got - expected).max()))
    return worst, len(samples)
