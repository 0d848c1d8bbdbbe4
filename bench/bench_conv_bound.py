"""How close the network on BEV maps runs to this CPU's own matrix-multiply speed, fp32 and int8, in ONNX Runtime.

The latency targets of docs/benchmarks.md are a question of arithmetic on a given CPU: the network's convolutions
are ``MACS`` multiply-adds per call, and the CPU multiplies dense matrices at some best rate it can reach with these
threads (measured here: torch's fp32 GEMM, ONNX Runtime's uint8 x int8 ``MatMulInteger``, the kernels its int8
convolutions use). ``MACS / rate`` is the least time the convolutions can take on this machine with these kernels;
printed per precision against the network's measured p50 on BEV maps of real sweeps (their ratio is how much of the
CPU's GEMM speed the network gets), and the predictor's whole prediction on the same sweeps in ONNX Runtime (the
encoder and the cell states around the network included).

    python bench/bench_conv_bound.py [BAG] [--full] [--threads 2] [--repeats 5]
"""

from __future__ import annotations

import statistics
import time

import numpy as np
import torch

from selfsup_motion_ros.core.cpu import describe_cpu
from selfsup_motion_ros.inference import InferenceSettings, MotionPredictor
from selfsup_motion_ros.model.inputs import pack_sweeps
from selfsup_motion_ros.model.onnx_export import bev_maps, conv_multiply_adds, int8_network_bytes, onnx_bytes

from scenes import benchmarked_predictor, model_arguments, scene_inputs

GEMM_SIZE = 2048  # large enough for the GEMM kernels' best rate, small enough for a second per call


def best_rate(run, macs: int, *, calls: int = 8) -> float:
    """Multiply-adds per second of ``run`` at its best call (after two warm-ups): the rate the machine can reach."""
    for _ in range(2):
        run()
    best = min(_timed(run) for _ in range(calls))
    return macs / best


def _timed(run) -> float:
    started = time.perf_counter()
    run()
    return time.perf_counter() - started


def gemm_rates(threads: int) -> dict[str, float]:
    """precision -> the best dense GEMM rate [multiply-adds / s] of a GEMM_SIZE cube on ``threads`` threads."""
    import onnxruntime
    from onnx import TensorProto, helper, numpy_helper

    n = GEMM_SIZE
    a, b = torch.randn(n, n), torch.randn(n, n)
    fp32 = best_rate(lambda: a @ b, n ** 3)
    rng = np.random.default_rng(0)
    graph = helper.make_graph(
        [helper.make_node("MatMulInteger", ["x", "w", "x_zero"], ["y"])], "gemm",
        [helper.make_tensor_value_info("x", TensorProto.UINT8, [n, n])],
        [helper.make_tensor_value_info("y", TensorProto.INT32, [n, n])],
        [numpy_helper.from_array(rng.integers(-127, 128, (n, n), dtype=np.int8), "w"),
         numpy_helper.from_array(np.array(128, np.uint8), "x_zero")])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], ir_version=9)
    session = onnxruntime.InferenceSession(model.SerializeToString(), _session_options(threads),
                                           providers=["CPUExecutionProvider"])
    x = rng.integers(0, 256, (n, n), dtype=np.uint8)
    int8 = best_rate(lambda: session.run(None, {"x": x}), n ** 3)
    return {"fp32": fp32, "int8": int8}


def _session_options(threads: int):
    import onnxruntime

    options = onnxruntime.SessionOptions()
    options.intra_op_num_threads = threads
    options.log_severity_level = 3
    return options


def network_p50(graph: bytes, maps: list[np.ndarray], *, threads: int, repeats: int) -> float:
    """p50 [s] of the network on each of ``maps`` in ONNX Runtime, ``repeats`` rounds after one warm-up."""
    import onnxruntime

    session = onnxruntime.InferenceSession(graph, _session_options(threads), providers=["CPUExecutionProvider"])
    session.run(None, {"bev": maps[0]})
    return statistics.median(_timed(lambda m=m: session.run(None, {"bev": m})) for _ in range(repeats) for m in maps)


def prediction_p50(predictor: MotionPredictor, precision: str, calibration: list, inputs: list, *, threads: int,
                   repeats: int) -> float:
    """p50 [s] of the predictor's whole prediction (points -> maps -> network -> grid) in ONNX Runtime at
    ``precision`` (int8 calibrated on the ``calibration`` input frames), ``repeats`` rounds after one warm-up."""
    served = predictor.with_settings(InferenceSettings(runtime="onnxruntime", precision=precision,
                                                       num_threads=threads),
                                     calibration=calibration if precision == "int8" else ())
    served.predict(inputs[0], stamp_ns=0, frame_id="base_link")
    return statistics.median(_timed(lambda f=f: served.predict(f, stamp_ns=0, frame_id="base_link"))
                             for _ in range(repeats) for f in inputs)


def main() -> None:
    parser = model_arguments(__doc__.split("\n\n")[0], repeats=5)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    predictor = benchmarked_predictor(args)
    model, config = predictor.trained_model, predictor.config
    frames = scene_inputs(args.bag, config, count=7)
    maps = [bev_maps(model, *pack_sweeps([f]), 1) for f in frames]
    fp32 = onnx_bytes(model, after_encoder=True)
    graphs = {"fp32": fp32, "int8": int8_network_bytes(model, maps[:4])}
    macs = conv_multiply_adds(fp32)
    rates = gemm_rates(args.threads)
    print(f"{'paper-sized model (untrained)' if args.full else args.checkpoint}, {args.threads} threads, "
          f"{describe_cpu()}")
    print(f"  convolutions: {macs / 1e9:.2f} G multiply-adds per call, BEV maps {tuple(maps[0].shape)}")
    for precision, graph in graphs.items():
        measured = network_p50(graph, maps[4:], threads=args.threads, repeats=args.repeats)
        bound = macs / rates[precision]
        whole = prediction_p50(predictor, precision, frames[:4], frames[4:], threads=args.threads,
                               repeats=args.repeats)
        print(f"  {precision}: GEMM {rates[precision] / 1e9:6.1f} G/s -> convolutions >= {bound * 1e3:6.1f} ms; "
              f"network p50 {measured * 1e3:6.1f} ms (x{bound / measured:.2f} of the GEMM rate); "
              f"whole prediction p50 {whole * 1e3:6.1f} ms")


if __name__ == "__main__":
    main()
