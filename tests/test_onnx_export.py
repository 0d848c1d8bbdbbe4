"""ONNX export: the written graph in a plain ONNX Runtime session matches torch; metadata; the onnxruntime runtime."""

from __future__ import annotations

import json
from itertools import islice

import numpy as np
import onnxruntime
import pytest
import torch

from selfsup_motion_ros.cli import main as cli
from selfsup_motion_ros.config import load_config
from selfsup_motion_ros.core.config import to_dict
from selfsup_motion_ros.data.gt_samples import gt_samples
from selfsup_motion_ros.evaluation.protocol import evaluate_bags
from selfsup_motion_ros.inference import InferenceSettings, MotionPredictor
from selfsup_motion_ros.model.builder import build_model
from selfsup_motion_ros.model.inputs import pack_sweeps
from selfsup_motion_ros.model.onnx_export import (POINT_FEATURE_NAMES, conv_multiply_adds, export_onnx, graph_inputs,
                                                   int8_network_bytes, onnx_bytes)
from selfsup_motion_ros.training.checkpoint import save_checkpoint

SMALL = {"grid": {"x_range": [-16.0, 16.0], "y_range": [-16.0, 16.0], "cell_size": 0.5},
         "model": {"width_mult": 0.125, "motion_state": True, "head_speed_mps": 10.0}}


def _checkpoint(tmp_path, overrides=SMALL):
    """A model with non-trivial BatchNorm statistics and a state head that keeps about half the cells."""
    torch.manual_seed(0)
    config = load_config(overrides=overrides)
    model = build_model(config.model, config.grid).train()
    rng = np.random.default_rng(0)
    with torch.no_grad():
        for _ in range(3):
            frames = [np.c_[rng.uniform(-15, 15, (4000, 2)), rng.uniform(-1.5, 1.5, (4000, 1)),
                            rng.random((4000, 1))].astype(np.float32) for _ in range(config.model.num_frames)]
            model(*pack_sweeps([frames]), 1)
        if config.model.motion_state:  # centre the state logits: about half the cells are gated shut
            _, logit = model.eval()(*pack_sweeps([frames]), 1, with_state=True)
            model.net.state_head.out.bias -= logit.median()
    return save_checkpoint(tmp_path / "ckpt", model_state=model.state_dict(), config=to_dict(config), step=1)


def _session(path):
    options = onnxruntime.SessionOptions()
    options.log_severity_level = 3
    return onnxruntime.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


def test_exported_graph_matches_torch_on_real_sweeps(tmp_path, synthetic_bag):
    # A threshold other than the default: the graph's gate and the metadata must carry the one set.
    predictor = MotionPredictor.from_checkpoint(_checkpoint(tmp_path), overrides={"model": {"state_threshold": 0.4}})
    graph, meta_path = export_onnx(predictor.trained_model, tmp_path / "onnx", checkpoint_id=predictor.checkpoint_id,
                                   input_offsets_s=predictor.input_offsets_s)
    session = _session(graph)
    samples = list(islice(gt_samples(str(synthetic_bag), predictor.config), 3))
    assert len(samples) >= 2
    gated = 0
    for sample in samples:
        expected = predictor.predict(sample.frames, stamp_ns=sample.stamp_ns, frame_id="base_link").displacement
        inputs = graph_inputs(predictor.trained_model, *pack_sweeps([sample.frames]))
        assert inputs["point_features"].shape[1] == len(POINT_FEATURE_NAMES) and len(inputs["pillar_index"]) > 1000
        got = np.moveaxis(session.run(None, inputs)[0][0], 1, -1)  # (K, H, W, 2)
        assert got.shape == expected.shape == (3, 64, 64, 2)
        got = predictor.hold_ground_still(got, sample.frames[-1])  # the documented step after the graph
        assert np.abs(got - expected).max() <= 1e-4
        gated += int((np.abs(expected).sum(axis=(0, 3)) == 0).sum())
    assert 0 < gated < len(samples) * 64 * 64  # the state gate is in the graph and shuts some cells, not all
    meta = json.loads(meta_path.read_text())
    assert meta["encoder"] == "pillars" and meta["horizons_s"] == [0.5, 1.0, -0.5]
    assert meta["input_offsets_s"] == [-1.0, -0.5, 0.0] and meta["shape_hw"] == [64, 64]
    assert meta["motion_state_gate"] and meta["checkpoint_id"] == predictor.checkpoint_id
    assert meta["motion_state_threshold"] == 0.4
    assert [i["name"] for i in meta["inputs"]] == ["point_features", "pillar_index"]
    assert graph.stat().st_size < 1e6  # weights only: no constant BEV canvas


def test_onnxruntime_runtime_predicts_as_torch_and_takes_empty_sweeps(tmp_path):
    path = _checkpoint(tmp_path)
    torch_path = MotionPredictor.from_checkpoint(path)
    ort_path = MotionPredictor.from_checkpoint(path, settings=InferenceSettings(runtime="onnxruntime", num_threads=1))
    rng = np.random.default_rng(3)
    frames = [np.c_[rng.uniform(-15, 15, (3000, 2)), rng.uniform(-1.5, 1.5, (3000, 1)),
                    rng.random((3000, 1))].astype(np.float32) for _ in range(3)]
    a = torch_path.predict(frames, stamp_ns=1, frame_id="base_link")
    b = ort_path.predict(frames, stamp_ns=1, frame_id="base_link")
    assert np.abs(a.displacement - b.displacement).max() <= 1e-4 and np.array_equal(a.valid, b.valid)
    empty = [np.zeros((0, 4), np.float32)] * 3  # a sweep with nothing in the grid: no points, still a grid out
    assert np.abs(ort_path.predict(empty, stamp_ns=2, frame_id="base_link").displacement
                  - torch_path.predict(empty, stamp_ns=2, frame_id="base_link").displacement).max() <= 1e-4


def test_occupancy_models_export_their_bev_input(tmp_path):
    overrides = {**SMALL, "model": {**SMALL["model"], "encoder": "occupancy", "num_frames": 5, "motion_state": False}}
    predictor = MotionPredictor.from_checkpoint(_checkpoint(tmp_path, overrides))
    graph, meta_path = export_onnx(predictor.trained_model, tmp_path / "onnx", checkpoint_id="x",
                                   input_offsets_s=predictor.input_offsets_s)
    rng = np.random.default_rng(5)
    frames = [np.c_[rng.uniform(-15, 15, (3000, 2)), rng.uniform(-2.5, 1.5, (3000, 1)),
                    rng.random((3000, 1))].astype(np.float32) for _ in range(5)]
    inputs = graph_inputs(predictor.trained_model, *pack_sweeps([frames]))
    got = predictor.hold_ground_still(np.moveaxis(_session(graph).run(None, inputs)[0][0], 1, -1), frames[-1])
    expected = predictor.predict(frames, stamp_ns=1, frame_id="base_link").displacement
    assert np.abs(got - expected).max() <= 1e-4
    meta = json.loads(meta_path.read_text())
    assert meta["encoder"] == "occupancy" and meta["inputs"][0]["shape"][:3] == [1, 5, 13]


def test_export_command_and_bad_settings(tmp_path, synthetic_bag, capsys):
    path = _checkpoint(tmp_path)
    assert cli(["export", str(path), "--out", str(tmp_path / "cli"), "--check", str(synthetic_bag),
                "--check-sweeps", "2"]) == 0
    out = capsys.readouterr().out
    assert (tmp_path / "cli" / "motion.onnx").is_file() and "on 2 sweeps" in out
    worst = float(out.split("largest displacement difference ")[1].split(" m")[0])
    assert worst <= 1e-4  # after the ground step on both sides
    ground_still = json.loads((tmp_path / "cli" / "motion.json").read_text())["ground_still"]
    assert ground_still["share"] == 1.0 and ground_still["ground"]["cell_size"] == 2.0
    with pytest.raises(ValueError, match="runtime must be one of"):
        InferenceSettings(runtime="tensorrt")
    with pytest.raises(ValueError, match="onnxruntime runtime runs fp32"):
        InferenceSettings(runtime="onnxruntime", precision="bf16")


def test_runtime_auto_measures_each_runtime_and_keeps_the_fastest(tmp_path, monkeypatch):
    """``runtime: auto``: the fp32 paths (torch contiguous / channels-last, ONNX Runtime) are timed on the
    checkpoint and the fastest kept; bf16 leaves only torch's two (ONNX Runtime runs fp32). The choice follows
    the measured times: made slower, a runtime loses."""
    import time

    from selfsup_motion_ros.inference import fastest_runtime, path_name

    path = _checkpoint(tmp_path)
    torch_fp32 = MotionPredictor.from_checkpoint(path, settings=InferenceSettings(num_threads=1))
    chosen, timings = fastest_runtime(torch_fp32, repeats=2)
    assert set(timings) == {"torch", "torch_channels_last", "onnxruntime"} and all(t > 0 for t in timings.values())
    assert path_name(chosen.settings) == min(timings, key=timings.get)
    assert chosen.checkpoint_id == torch_fp32.checkpoint_id
    bf16 = MotionPredictor.from_checkpoint(path, settings=InferenceSettings(precision="bf16"))
    assert set(fastest_runtime(bf16, repeats=1)[1]) == {"torch", "torch_channels_last"}

    real_predict = MotionPredictor.predict

    def slow_torch(self, frames, **kwargs):
        if self.settings.runtime == "torch":
            time.sleep(0.5)
        return real_predict(self, frames, **kwargs)

    monkeypatch.setattr(MotionPredictor, "predict", slow_torch)
    chosen, timings = fastest_runtime(torch_fp32, repeats=2)
    assert chosen.settings.runtime == "onnxruntime" and timings["torch"] >= 500


def test_int8_runtime_is_calibrated_on_real_sweeps_and_stays_near_fp32(tmp_path, synthetic_bag):
    path = _checkpoint(tmp_path)
    fp32 = MotionPredictor.from_checkpoint(path)
    samples = list(islice(gt_samples(str(synthetic_bag), fp32.config), 3))
    int8 = fp32.with_settings(InferenceSettings(runtime="onnxruntime", precision="int8", num_threads=1),
                              calibration=[s.frames for s in samples])
    agree, relative = [], []
    for sample in samples:
        a = fp32.predict(sample.frames, stamp_ns=1, frame_id="base_link").displacement
        b = int8.predict(sample.frames, stamp_ns=1, frame_id="base_link").displacement
        assert b.shape == a.shape and np.isfinite(b).all()
        moving_a, moving_b = np.abs(a).sum(axis=(0, 3)) > 0, np.abs(b).sum(axis=(0, 3)) > 0
        agree.append((moving_a == moving_b).mean())
        both = moving_a & moving_b
        relative.append(np.abs(a - b)[:, both].mean() / np.abs(a)[:, both].mean())
    assert min(agree) > 0.95 and max(relative) < 0.03, (agree, relative)


def test_int8_needs_onnxruntime_and_calibration(tmp_path):
    with pytest.raises(ValueError, match="onnxruntime"):
        InferenceSettings(precision="int8")
    with pytest.raises(ValueError, match="calibration"):
        MotionPredictor.from_checkpoint(_checkpoint(tmp_path),
                                        settings=InferenceSettings(runtime="onnxruntime", precision="int8"))
    with pytest.raises(ValueError, match="calibration bag"):
        evaluate_bags({"x": _checkpoint(tmp_path)}, ["unused"], out=tmp_path / "eval", bag_config=load_config(),
                      settings=InferenceSettings(runtime="onnxruntime", precision="int8"))


def _untrained_with_maps():
    """An untrained small model and two (1, T, C, H, W) random BEV maps to calibrate its int8 network on."""
    config = load_config(overrides=SMALL)
    model = build_model(config.model, config.grid).eval()
    height, width = config.grid.shape
    maps = [np.random.default_rng(i).random((1, config.model.num_frames, model.encoder.out_channels, height, width),
                                            dtype=np.float32) for i in range(2)]
    return model, maps


def _quantised(graph, nodes) -> list[str]:
    """The names of ``nodes`` of an ONNX ``graph`` whose every input comes from a DequantizeLinear (run in int8)."""
    dequantised = {o for n in graph.node if n.op_type == "DequantizeLinear" for o in n.output}
    return [n.name for n in nodes if all(i in dequantised for i in n.input)]


def test_int8_quantises_every_conv_even_with_weights_the_export_shares():
    # Untrained, every folded conv bias is zero: the exporter keeps one and feeds the others through Identity nodes,
    # which the quantiser does not take as biases (those convs then stayed fp32).
    import onnx

    model, maps = _untrained_with_maps()
    shared = onnx.load_from_string(onnx_bytes(model, after_encoder=True))
    assert any(n.op_type == "Identity" for n in shared.graph.node)  # the case this guards against
    graph = onnx.load_from_string(int8_network_bytes(model, maps)).graph
    convs = [n for n in graph.node if n.op_type == "Conv"]
    assert convs and _quantised(graph, convs) == [n.name for n in convs], \
        sorted({n.name for n in convs} - set(_quantised(graph, convs)))


def test_int8_leaves_the_named_nodes_in_fp32():
    # OpenVINO's low-precision pass does not take the motion head's quantised Mul by a constant (bench_openvino.py)
    import onnx

    model, maps = _untrained_with_maps()
    fp32 = onnx.load_from_string(onnx_bytes(model, after_encoder=True))
    head_muls = [n.name for n in fp32.graph.node if "/head/" in n.name and n.op_type == "Mul"]
    assert head_muls

    def quantised_head_muls(graph_bytes: bytes) -> set[str]:
        graph = onnx.load_from_string(graph_bytes).graph
        return set(_quantised(graph, [n for n in graph.node if n.name in head_muls]))

    assert quantised_head_muls(int8_network_bytes(model, maps)) == set(head_muls)
    assert quantised_head_muls(int8_network_bytes(model, maps, fp32_nodes=head_muls)) == set()


def _graph(module: torch.nn.Module, example: torch.Tensor, **export) -> bytes:
    import io

    buffer = io.BytesIO()
    torch.onnx.export(module.eval(), (example,), buffer, input_names=["x"], opset_version=18, dynamo=False, **export)
    return buffer.getvalue()


def test_conv_multiply_adds_by_hand():
    convs = torch.nn.Sequential(torch.nn.Conv2d(3, 8, 3, padding=1),
                                torch.nn.Conv2d(8, 8, 3, stride=2, padding=1, groups=4))
    # (8 x 16 x 16 outputs) x (3 x 3 x 3) + (8 x 8 x 8 outputs) x (8 / 4 x 3 x 3)
    assert conv_multiply_adds(_graph(convs, torch.zeros(1, 3, 16, 16))) == 55_296 + 9_216
    dynamic = _graph(convs, torch.zeros(1, 3, 16, 16), dynamic_axes={"x": {2: "height"}})
    with pytest.raises(ValueError, match="not static"):
        conv_multiply_adds(dynamic)


def test_conv_multiply_adds_of_the_exported_network():
    # The STPN layer table (stpn.py) at width 1/8 on 64 x 64 cells, T = 3 sweeps, then the motion and state heads.
    model, _ = _untrained_with_maps()
    c0, c1, c2, c3, c4 = 4, 8, 16, 32, 64
    channels, cells = model.encoder.out_channels, 64 * 64
    assert model.net.backbone.num_frames == 3 and model.net.state_head is not None
    per_sweep = (cells * 9 * (channels * c0 + c0 * c0) + cells // 4 * 9 * (c0 * c1 + c1 * c1)
                 + cells // 4 * c1 * c1 + cells // 16 * 9 * (c1 * c2 + c2 * c2))  # pre, stage 1, temporal 1, stage 2
    once = (cells // 16 * c2 * c2 * 3 + cells // 64 * 9 * (c2 * c3 + c3 * c3) + cells // 256 * 9 * (c3 * c4 + c4 * c4)
            + cells // 64 * 9 * ((c4 + c3) * c3 + c3 * c3) + cells // 16 * 9 * ((c3 + c2) * c2 + c2 * c2)
            + cells // 4 * 9 * ((c2 + c1) * c1 + c1 * c1) + cells * 9 * ((c1 + c0) * c0 + c0 * c0))
    heads = cells * (9 * c0 * c0 + c0 * model.net.head.out.out_channels) + cells * (9 * c0 * c0 + c0)
    assert conv_multiply_adds(onnx_bytes(model, after_encoder=True)) == 3 * per_sweep + once + heads
