"""OpenVINO against ONNX Runtime on the network on BEV maps, fp32 and int8, round-robin in one run.

OpenVINO is not a runtime of this package (docs/benchmarks.md says why); this measures whether it should be, on this
machine: ``pip install openvino`` first. Paths, each on the same BEV maps of real sweeps: ONNX Runtime fp32 (the
baseline), OpenVINO f32 (``INFERENCE_PRECISION_HINT`` f32, so no bf16 on AMX CPUs), and the int8 graph of
``model.onnx_export.int8_network_bytes`` with the motion head's nodes after its convolutions kept in fp32 (OpenVINO's
low-precision pass does not take the head's Mul by a constant), in ONNX Runtime and in OpenVINO. Printed per path:
p50 latency, the ratio to the baseline, the largest displacement difference from it [m].

    pip install openvino
    python bench/bench_openvino.py [BAG] [--full] [--threads 2] [--repeats 3]
"""

from __future__ import annotations

import importlib.util
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from selfsup_motion_ros.core.cpu import describe_cpu
from selfsup_motion_ros.model.inputs import pack_sweeps
from selfsup_motion_ros.model.onnx_export import bev_maps, int8_network_bytes, onnx_bytes

from scenes import benchmarked_predictor, model_arguments, scene_inputs

BASELINE = "onnxruntime fp32"


def head_fp32_nodes(graph: bytes) -> list[str]:
    """The motion head's nodes after its convolutions (the scale by a constant and the reshape)."""
    import onnx

    return [n.name for n in onnx.load_from_string(graph).graph.node
            if "/head/" in n.name and n.op_type not in ("Conv", "Relu")]


def runners(model, calibration: list[np.ndarray], *, threads: int) -> dict[str, object]:
    """name -> callable (1, T, C, H, W) maps -> (1, K, 2, H, W) displacement, for each path."""
    import onnxruntime
    import openvino

    fp32 = onnx_bytes(model, after_encoder=True)
    int8 = int8_network_bytes(model, calibration, fp32_nodes=head_fp32_nodes(fp32))
    options = onnxruntime.SessionOptions()
    options.intra_op_num_threads = threads
    options.log_severity_level = 3
    core = openvino.Core()
    settings = {"INFERENCE_NUM_THREADS": threads, "PERFORMANCE_HINT": "LATENCY", "INFERENCE_PRECISION_HINT": "f32"}
    paths = {}
    with tempfile.TemporaryDirectory() as tmp:
        for precision, graph in (("fp32", fp32), ("int8", int8)):
            session = onnxruntime.InferenceSession(graph, options, providers=["CPUExecutionProvider"])
            paths[f"onnxruntime {precision}"] = lambda maps, s=session: s.run(None, {"bev": maps})[0]
            path = Path(tmp) / f"{precision}.onnx"  # OpenVINO reads ONNX from a file
            path.write_bytes(graph)
            compiled = core.compile_model(core.read_model(str(path)), "CPU", settings)
            paths[f"openvino {'f32' if precision == 'fp32' else precision}"] = lambda maps, c=compiled: c(maps)[0]
    return paths


def main() -> None:
    parser = model_arguments(__doc__.split("\n\n")[0], repeats=3)
    args = parser.parse_args()
    if importlib.util.find_spec("openvino") is None:  # not a dependency: `make bench` goes on without it
        print("bench_openvino: OpenVINO is not installed (pip install openvino); nothing measured")
        return
    torch.set_num_threads(args.threads)
    predictor = benchmarked_predictor(args)
    model, config = predictor.trained_model, predictor.config
    frames = scene_inputs(args.bag, config, count=7)
    maps = [bev_maps(model, *pack_sweeps([f]), 1) for f in frames]
    paths = runners(model, maps[:4], threads=args.threads)
    timed = maps[4:]
    reference = [paths[BASELINE](m) for m in timed]
    for run in paths.values():  # warm-up: the first calls allocate
        run(timed[0])
    times = {name: [] for name in paths}
    largest = dict.fromkeys(paths, 0.0)
    for _ in range(args.repeats):
        for index, m in enumerate(timed):
            for name, run in paths.items():
                started = time.perf_counter()
                out = run(m)
                times[name].append(time.perf_counter() - started)
                largest[name] = max(largest[name], float(np.abs(out - reference[index]).max()))
    print(f"{'paper-sized model (untrained)' if args.full else args.checkpoint}, {args.threads} threads, "
          f"{describe_cpu()}")
    base = statistics.median(times[BASELINE])
    for name, t in times.items():
        p50 = statistics.median(t)
        print(f"  {name:20s} p50 {p50 * 1e3:8.1f} ms  x{base / p50:5.2f}  max difference {largest[name]:.2e} m")


if __name__ == "__main__":
    main()
