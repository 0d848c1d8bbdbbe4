"""Optical flow backends: DIS recovers a known shift at every working scale; RAFT loads only local weights."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from selfsup_motion_ros.labels.config import FlowConfig
from selfsup_motion_ros.labels.ego_flow import FlowField
from selfsup_motion_ros.labels.flow import DisFlow, RaftFlow, make_flow_backend, warp_by_flow


def textured(height: int = 120, width: int = 200, seed: int = 0) -> np.ndarray:
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    rng = np.random.default_rng(seed)
    img = 128 + 60 * np.sin(u / 5.0 + rng.uniform()) * np.cos(v / 7.0) + 40 * np.sin((u + 2 * v) / 11.0)
    return np.repeat(np.clip(img, 0, 255).astype(np.uint8)[..., None], 3, axis=2)


@pytest.mark.parametrize("preset,scale", [("ultrafast", 0.5), ("fast", 1.0), ("medium", 0.5)])
def test_dis_recovers_shift_at_full_resolution(preset, scale):
    image = textured()
    shifted = np.roll(image, (2, 4), axis=(0, 1))  # content moves +4 px in u, +2 px in v
    flow = DisFlow(preset=preset, scale=scale)(image, shifted)
    assert flow.shape == (120, 200, 2) and flow.dtype == np.float32
    inner = flow[20:-20, 20:-20].reshape(-1, 2)
    assert np.allclose(np.median(inner, axis=0), [4.0, 2.0], atol=0.3)


def test_flow_field_samples_the_working_grid_as_the_resized_full_flow():
    rng = np.random.default_rng(3)
    values = rng.normal(0, 5, (10, 20, 2)).astype(np.float32)  # a working grid a quarter of 80 x 40
    field = FlowField(values, (80, 40))
    full = field.full()
    assert full.shape == (40, 80, 2) and np.array_equal(full, cv2.resize(values, (80, 40)))
    # At full-resolution pixel centres the field gives what cv2.resize's bilinear upsampling gives.
    v, u = np.mgrid[0:40, 0:80]
    uv = np.c_[u.ravel(), v.ravel()].astype(np.float64)
    assert np.allclose(field.at(uv), full.reshape(-1, 2), atol=1e-4)
    # Hand case: a field of one value per column is sampled between the two nearest columns.
    ramp = FlowField(np.repeat(np.arange(4, dtype=np.float32)[None, :, None], 2, axis=2).repeat(2, axis=0), (8, 4))
    assert np.allclose(ramp.at(np.array([[2.5, 1.0], [0.0, 0.0], [7.0, 3.0]])), [[1.0, 1.0], [0.0, 0.0], [3.0, 3.0]])
    same = FlowField.full_resolution(full)
    assert same.image_size == (80, 40) and np.array_equal(same.at(uv[:5]), full.reshape(-1, 2)[:5])


def test_dis_field_is_its_full_flow_at_the_working_resolution():
    image = textured(120, 200)
    shifted = np.roll(image, (2, 4), axis=(0, 1))
    dis = DisFlow(preset="ultrafast", scale=0.5)
    field = dis.field(image, shifted)
    assert dis.working_size(200, 120) == (100, 60) and field.values.shape == (60, 100, 2)
    assert field.image_size == (200, 120)
    assert np.allclose(np.median(field.values[10:-10, 10:-10].reshape(-1, 2), axis=0), [4.0, 2.0], atol=0.3)
    assert np.allclose(dis(image, shifted), field.full(), atol=1e-5)
    with pytest.raises(ValueError, match="working size"):
        dis.field(image, shifted, initial=np.zeros((120, 200, 2), np.float32))


def test_flow_rejects_mismatched_images_and_bad_options():
    with pytest.raises(ValueError, match="one size"):
        DisFlow()(textured(), textured(100, 200))
    with pytest.raises(ValueError, match="preset"):
        DisFlow(preset="slow")
    with pytest.raises(ValueError, match="scale"):
        FlowConfig(scale=1.5)


def test_raft_missing_weights_names_the_file(tmp_path):
    missing = tmp_path / "raft_small.pth"
    with pytest.raises(FileNotFoundError, match=str(missing)):
        RaftFlow(weights=missing, model="raft_small")
    with pytest.raises(FileNotFoundError, match="raft_weights is empty"):
        make_flow_backend(FlowConfig(backend="raft", raft_model="raft_small"))


def test_raft_loads_local_weights_and_runs(tmp_path):
    from torchvision.models.optical_flow import raft_small

    torch.manual_seed(0)
    path = tmp_path / "raft_small_random.pth"
    torch.save(raft_small(weights=None).state_dict(), path)
    backend = make_flow_backend(FlowConfig(backend="raft", raft_model="raft_small", raft_weights=str(path),
                                           raft_iters=2, scale=1.0))
    flow = backend(textured(60, 90), textured(60, 90, seed=1))
    assert flow.shape == (60, 90, 2) and np.all(np.isfinite(flow))
    with pytest.raises(ValueError, match="do not fit raft_large"):
        RaftFlow(weights=path, model="raft_large")


def test_dis_refines_an_initial_flow_for_large_motion():
    image = textured(120, 300)
    shifted = np.roll(image, 60, axis=1)  # 60 px: beyond what DIS finds alone at this size
    seed = np.zeros((120, 300, 2), np.float32)
    seed[..., 0] = 55.0
    seeded = DisFlow(preset="fast", scale=1.0)(image, shifted, initial=seed)
    alone = DisFlow(preset="fast", scale=1.0)(image, shifted)
    assert np.allclose(np.median(seeded[20:-20, 80:-20].reshape(-1, 2), axis=0), [60.0, 0.0], atol=0.5)
    assert abs(np.median(alone[20:-20, 80:-20, 0]) - 60.0) > 10.0
    with pytest.raises(ValueError, match="initial flow must be"):
        DisFlow()(image, shifted, initial=seed[:10])


def test_dis_takes_a_grey_frame_beside_a_colour_one_and_16_bit_mono():
    image = textured()
    shifted = np.roll(image, (2, 4), axis=(0, 1))
    grey = shifted[..., 0].copy()  # a mono8 frame (or grey JPEG) of a colour camera
    deep = image[..., 0].astype(np.uint16) * 257  # the same content as 16-bit mono
    for first, second in ((image, grey), (deep, grey)):
        flow = DisFlow(preset="fast", scale=1.0)(first, second)
        assert np.allclose(np.median(flow[20:-20, 20:-20].reshape(-1, 2), axis=0), [4.0, 2.0], atol=0.3)
    with pytest.raises(ValueError, match="8- or 16-bit"):
        DisFlow()(image.astype(np.float32), image)
    with pytest.raises(ValueError, match="mono or"):
        DisFlow()(np.zeros((40, 40, 4), np.uint8), np.zeros((40, 40, 4), np.uint8))


def test_a_working_width_caps_the_working_resolution_of_large_images():
    from selfsup_motion_ros.labels.config import working_scale

    assert working_scale(800, scale=0.5) == 0.5  # no cap: the fraction alone
    assert working_scale(800, scale=0.5, max_width=400) == 0.5  # already 400 px wide
    assert working_scale(1920, scale=0.5, max_width=480) == 0.25
    rng = np.random.default_rng(0)
    image = cv2.resize(rng.uniform(0, 255, (27, 48)).astype(np.float32), (192, 108)).astype(np.uint8)
    shifted = np.roll(image, 4, axis=1)
    flow = DisFlow(preset="medium", scale=1.0, max_width=96)(image, shifted)
    assert flow.shape == (108, 192, 2) and abs(float(np.median(flow[20:-20, 20:-20, 0])) - 4.0) < 1.0
    with pytest.raises(ValueError, match="max_width"):
        DisFlow(max_width=-1)


def test_warp_by_flow_brings_a_shifted_image_back():
    image = textured()[..., 0]
    shifted = np.roll(image, (2, 4), axis=(0, 1))  # content moves +4 px in u, +2 px in v
    flow = np.zeros((120, 200, 2), np.float32)
    flow[...] = (4.0, 2.0)
    assert np.array_equal(warp_by_flow(shifted, flow)[10:-10, 10:-10], image[10:-10, 10:-10])
    with pytest.raises(ValueError, match=r"flow must be \(120, 200, 2\)"):
        warp_by_flow(shifted, flow[:60])


def test_dis_measures_the_residual_against_the_second_image_warped_by_the_seed():
    # A weakly textured near surface moving 60 px over a background moving 5 px, the seed 3 px short on it.
    image = textured(120, 300)
    v, u = np.mgrid[0:120, 0:300]
    near = (u >= 100) & (u < 220) & (v >= 30) & (v < 100)
    second = np.roll(image, 5, axis=1)
    smooth = textured(120, 300, seed=3)
    second[np.roll(near, 60, axis=1)] = smooth[near]  # the surface's content, 60 px on
    image[near] = smooth[near]
    seed = np.zeros((120, 300, 2), np.float32)
    seed[..., 0] = np.where(near, 57.0, 5.0)
    flow = DisFlow(preset="medium", scale=1.0, warp=True)(image, second, initial=seed)
    inside = near & (u >= 115) & (u < 205) & (v >= 40) & (v < 90)
    assert np.median(flow[inside, 0]) == pytest.approx(60.0, abs=0.5)
    assert np.median(flow[..., 1][inside]) == pytest.approx(0.0, abs=0.5)
    background = ~near & (u >= 20) & (u < 80)
    assert np.median(flow[background, 0]) == pytest.approx(5.0, abs=0.5)
    # without a seed warping does nothing: the plain flow
    alone = DisFlow(preset="medium", scale=1.0, warp=True)(image, second)
    assert np.array_equal(alone, DisFlow(preset="medium", scale=1.0)(image, second))
