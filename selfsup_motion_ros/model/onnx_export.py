"""ONNX export of a trained model, and an ONNX Runtime twin of the predictor's network.

The graph holds every learned part and everything after it: for the pillar encoder, the pillar net's Linear (with its
BatchNorm folded in), ReLU and max-scatter into the BEV maps, then the STPN, the motion head and, when the model has
one, the motion-state gate. What comes before is bookkeeping a C++ stack writes in a few lines, and is specified
exactly (docs/onnx.md) and implemented once here (``graph_inputs``): points in the current ego frame, cropped to the
grid, the ego box removed, at most ``max_points_per_pillar`` points per pillar, 9 features per point.

Inputs (batch of one window):
    pillars: ``point_features`` (M, 9) float32 [m, m, m, intensity, m, m, m, m, m] and ``pillar_index`` (M,) int64
        ``t * H * W + row * W + col`` (t = input sweep, oldest first). occupancy: ``bev`` (1, T, C, H, W) float32.
Output: ``displacement`` (1, K, 2, H, W) float32 [m] at the metadata's ``horizons_s``, channel 0 along +x.
"""

from __future__ import annotations

import io
import json
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from selfsup_motion_ros.core.bev import GridConfig
from selfsup_motion_ros.core.config import to_dict
from selfsup_motion_ros.model.builder import BevMotionModel
from selfsup_motion_ros.model.export import prepare_for_inference
from selfsup_motion_ros.model.pillars import PillarFeatureNet

ONNX_OPSET = 18  # ScatterElements with reduction "max" (the pillar max) needs opset 18
FORMAT = "selfsup-motion-onnx/1"
POINT_FEATURE_NAMES = ("x", "y", "z", "intensity", "dx_mean", "dy_mean", "dz_mean", "dx_centre", "dy_centre")


class PillarGraph(nn.Module):
    """The exported network of a pillar model: (M, 9) point features, (M,) pillar ids -> (1, K, 2, H, W)."""

    def __init__(self, model: BevMotionModel) -> None:
        super().__init__()
        self.encoder = model.encoder
        self.net = model.net

    def forward(self, point_features: torch.Tensor, pillar_index: torch.Tensor) -> torch.Tensor:
        height, width = self.encoder.grid.shape
        bev = self.encoder.encode(point_features, pillar_index, batch_size=1, height=height, width=width)
        return self.net(bev)


class BevGraph(nn.Module):
    """The exported network of an occupancy model: (1, T, C, H, W) BEV -> (1, K, 2, H, W)."""

    def __init__(self, model: BevMotionModel) -> None:
        super().__init__()
        self.net = model.net

    def forward(self, bev: torch.Tensor) -> torch.Tensor:
        return self.net(bev)


def _is_pillars(model: BevMotionModel) -> bool:
    return isinstance(model.encoder, PillarFeatureNet)


def graph_inputs(model: BevMotionModel, points: torch.Tensor, frame_index: torch.Tensor) -> dict[str, np.ndarray]:
    """The ONNX graph's inputs for one window: points (N, 4) x, y, z [m], intensity of its T sweeps and
    frame_index (N,) 0..T-1 (``model.inputs.pack_sweeps`` of one window)."""
    with torch.no_grad():
        if _is_pillars(model):
            features, pillar, _ = model.encoder.pillar_inputs(points, frame_index, 1)
            return {"point_features": features.float().numpy(), "pillar_index": pillar.numpy()}
        return {"bev": bev_maps(model, points, frame_index, 1)}


def bev_maps(model: BevMotionModel, points: torch.Tensor, frame_index: torch.Tensor, batch_size: int) -> np.ndarray:
    """(B, T, C, H, W) contiguous float32 BEV maps of ``model``'s encoder (torch): the network graph's input."""
    with torch.inference_mode():
        return np.ascontiguousarray(model.encoder(points, frame_index, batch_size).float().numpy())


def _frozen_copy(model: BevMotionModel) -> BevMotionModel:
    """An eval-only CPU copy with BatchNorm folded: the predictor's own fast-path copy."""
    return prepare_for_inference(model).model.cpu()


def onnx_bytes(model: BevMotionModel, *, after_encoder: bool = False) -> bytes:
    """The serialised ONNX graph of ``model`` (an eval copy with BatchNorm folded; ``model`` is not changed): the
    exported contract (docs/onnx.md), or with ``after_encoder`` only the network on the (1, T, C, H, W) BEV maps
    the encoder makes (what this package's ONNX Runtime runtime runs)."""
    frozen = _frozen_copy(model)
    height, width = frozen.grid.shape
    num_frames = frozen.encoder.num_frames
    if _is_pillars(frozen) and not after_encoder:
        graph: nn.Module = PillarGraph(frozen)
        # Any valid example works: the point count is a dynamic axis and no branch depends on the values.
        count = 64
        example = (torch.zeros(count, len(POINT_FEATURE_NAMES)),
                   torch.arange(count, dtype=torch.int64) * (num_frames * height * width // count))
        names, axes = ["point_features", "pillar_index"], {"point_features": {0: "points"},
                                                           "pillar_index": {0: "points"}}
    else:
        graph = BevGraph(frozen)
        example = (torch.zeros(1, num_frames, frozen.encoder.out_channels, height, width),)
        names, axes = ["bev"], None
    buffer = io.BytesIO()
    torch.onnx.export(graph.eval(), example, buffer, input_names=names, output_names=["displacement"],
                      dynamic_axes=axes, opset_version=ONNX_OPSET, dynamo=False)
    return buffer.getvalue()


def export_metadata(model: BevMotionModel, *, checkpoint_id: str, input_offsets_s: tuple[float, ...],
                    ground_still: dict[str, Any] | None = None) -> dict[str, Any]:
    """What a runtime outside this package needs beside the graph: grid, frames, horizons, input layout, units, and
    the step after it (``ground_still``: the share of ground points that holds a cell still and the ground
    estimate's settings, ``MotionPredictor.hold_ground_still``; None when off)."""
    grid: GridConfig = model.grid
    meta: dict[str, Any] = {
        "format": FORMAT, "checkpoint_id": checkpoint_id, "opset": ONNX_OPSET,
        "encoder": "pillars" if _is_pillars(model) else "occupancy",
        "grid": to_dict(grid), "shape_hw": list(grid.shape),
        "input_offsets_s": list(input_offsets_s), "horizons_s": list(model.horizons_s),
        "ego_box_xy_m": None if model.encoder.ego_box is None else list(model.encoder.ego_box),
        "motion_state_gate": model.net.state_head is not None,
        # The gate's moving probability below which a cell is shut (in the graph already; for the reader).
        "motion_state_threshold": model.net.state_threshold if model.net.state_head is not None else None,
        "ground_still": ground_still,
        "output": {"name": "displacement", "shape": [1, len(model.horizons_s), 2, *grid.shape], "unit": "m",
                   "channels": ["x (forward, along columns)", "y (left, along rows)"],
                   "frame": "the current sweep's ego frame (base_link); ego motion excluded"},
    }
    if _is_pillars(model):
        meta["inputs"] = [
            {"name": "point_features", "shape": ["M", len(POINT_FEATURE_NAMES)], "dtype": "float32",
             "columns": list(POINT_FEATURE_NAMES)},
            {"name": "pillar_index", "shape": ["M"], "dtype": "int64", "value": "t * H * W + row * W + col"}]
        meta["max_points_per_pillar"] = model.encoder.max_points_per_pillar
    else:
        meta["inputs"] = [{"name": "bev", "shape": [1, model.encoder.num_frames, model.encoder.out_channels,
                                                    *grid.shape], "dtype": "float32"}]
        meta["height_bin_size_m"] = model.encoder.height_bin_size
    return meta


def export_onnx(model: BevMotionModel, out_dir: str | Path, *, checkpoint_id: str,
                input_offsets_s: tuple[float, ...], ground_still: dict[str, Any] | None = None) -> tuple[Path, Path]:
    """Write OUT/motion.onnx and OUT/motion.json (``export_metadata``); returns both paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    graph_path, meta_path = out / "motion.onnx", out / "motion.json"
    graph_path.write_bytes(onnx_bytes(model))
    meta = export_metadata(model, checkpoint_id=checkpoint_id, input_offsets_s=input_offsets_s,
                           ground_still=ground_still)
    meta_path.write_text(json.dumps(meta, indent=2) + "\n")
    return graph_path, meta_path


def _unshared_initializers(graph_bytes: bytes) -> bytes:
    """The graph with every Identity of an initializer replaced by a copy of it.

    The exporter stores equal weights once and feeds their other users through Identity nodes (an untrained model's
    folded conv biases are all zero); the quantiser takes only initializers as conv biases, so it left those convs
    in fp32 between dequantise and quantise nodes.
    """
    import onnx
    from onnx import numpy_helper

    proto = onnx.load_from_string(graph_bytes)
    initializers = {i.name: i for i in proto.graph.initializer}
    for node in [n for n in proto.graph.node if n.op_type == "Identity" and n.input[0] in initializers]:
        proto.graph.initializer.append(numpy_helper.from_array(numpy_helper.to_array(initializers[node.input[0]]),
                                                               name=node.output[0]))
        proto.graph.node.remove(node)
    return proto.SerializeToString()


def conv_multiply_adds(graph: bytes) -> int:
    """Multiply-adds per call of every Conv node of the serialised ONNX ``graph``: output elements x kernel elements
    x input channels per group. Needs static shapes (``onnx_bytes(after_encoder=True)`` has them) and the weights as
    initialisers (directly or through Identity nodes, as the exporter shares equal ones); raises ValueError naming the
    node otherwise."""
    import onnx
    from onnx import shape_inference

    model = shape_inference.infer_shapes(onnx.load_from_string(graph))
    shapes = {v.name: [d.dim_value for d in v.type.tensor_type.shape.dim]
              for v in [*model.graph.value_info, *model.graph.output]}
    weights = {w.name: list(w.dims) for w in model.graph.initializer}
    for node in model.graph.node:
        if node.op_type == "Identity" and node.input[0] in weights:
            weights[node.output[0]] = weights[node.input[0]]
    total = 0
    for node in model.graph.node:
        if node.op_type != "Conv":
            continue
        output = shapes.get(node.output[0])
        if node.input[1] not in weights or not output or not all(output):
            raise ValueError(f"conv {node.name!r}: its weight is no initialiser or its output shape is not static "
                             f"(output shape {output})")
        total += int(np.prod(output)) * int(np.prod(weights[node.input[1]][1:]))
    return total


def int8_network_bytes(model: BevMotionModel, calibration_maps: Sequence[np.ndarray], *,
                       fp32_nodes: Sequence[str] = ()) -> bytes:
    """The network on BEV maps (``onnx_bytes(after_encoder=True)``) quantised to int8 after training (ONNX Runtime
    static QDQ: per-channel int8 weights, uint8 activations, their ranges from ``calibration_maps``, each
    (1, T, C, H, W) float32 maps of real sweeps); the graph nodes named in ``fp32_nodes`` stay fp32."""
    from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    if not calibration_maps:
        raise ValueError("int8 quantisation needs calibration maps (BEV maps of real sweeps), got none")

    class Maps(CalibrationDataReader):
        def __init__(self) -> None:
            self._maps = iter({"bev": np.ascontiguousarray(m, dtype=np.float32)} for m in calibration_maps)

        def get_next(self):
            return next(self._maps, None)

    with tempfile.TemporaryDirectory() as tmp:
        fp32, prepared, int8 = (Path(tmp) / name for name in ("fp32.onnx", "prepared.onnx", "int8.onnx"))
        fp32.write_bytes(_unshared_initializers(onnx_bytes(model, after_encoder=True)))
        quant_pre_process(str(fp32), str(prepared), skip_symbolic_shape=True)  # the symbolic pass fails on STPN
        quantize_static(str(prepared), str(int8), Maps(), quant_format=QuantFormat.QDQ,
                        activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8, per_channel=True,
                        nodes_to_exclude=list(fp32_nodes))
        return int8.read_bytes()


class OnnxRuntimeModel:
    """The predictor's network on ONNX Runtime: same call and output as ``model.export.InferenceModel``.

    The encoder (pillars and their scatter into BEV maps, or the occupancy grid) runs in torch and the network on
    its maps in ONNX Runtime: the scatter as ONNX ops costs more than the whole network on the shipped CPU model
    (docs/benchmarks.md). The exported contract for use outside this package stays the whole graph.

    Args:
        model: the trained model (its network is exported in memory).
        num_threads: ONNX Runtime intra-op threads (0 = its default, every core).
        calibration: inputs ``(points, frame_index)`` of one window each (``model.inputs.pack_sweeps``) of real
            sweeps: when given, the network runs in int8 (``int8_network_bytes``) calibrated on their BEV maps.
    """

    def __init__(self, model: BevMotionModel, *, num_threads: int = 0,
                 calibration: Sequence[tuple[torch.Tensor, torch.Tensor]] = ()) -> None:
        import onnxruntime

        if num_threads < 0:
            raise ValueError(f"num_threads must be >= 0, got {num_threads}")
        self.model = _frozen_copy(model)
        if calibration:
            graph = int8_network_bytes(self.model, [bev_maps(self.model, points, index, 1)
                                                    for points, index in calibration])
        else:
            graph = onnx_bytes(self.model, after_encoder=True)
        options = onnxruntime.SessionOptions()
        options.intra_op_num_threads = num_threads
        options.log_severity_level = 3
        self.session = onnxruntime.InferenceSession(graph, options, providers=["CPUExecutionProvider"])

    @property
    def horizons_s(self) -> tuple[float, ...]:
        return self.model.horizons_s

    @property
    def grid(self) -> GridConfig:
        return self.model.grid

    def __call__(self, points: torch.Tensor, frame_index: torch.Tensor, batch_size: int) -> torch.Tensor:
        """points (N, 4), frame_index (N,) of ``batch_size`` windows -> (B, K, 2, H, W) float32 displacement [m]."""
        bev = bev_maps(self.model, points, frame_index, batch_size)
        return torch.cat([torch.from_numpy(self.session.run(None, {"bev": bev[b:b + 1]})[0])
                          for b in range(batch_size)])
