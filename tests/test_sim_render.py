"""Building blocks of the fast camera and LiDAR paths: floor-based modulo, planar slab test, the batched small-face
rasteriser against the single-face one, planar face shading, the colour write-out and bands of rows (a
rolling-shutter image)."""

import dataclasses
import math

import numpy as np
import pytest

from selfsup_motion_ros.sim.boxes import ray_box_hits
from selfsup_motion_ros.sim.camera import Camera, _put
from selfsup_motion_ros.sim.config import SimConfig
from selfsup_motion_ros.sim.materials import KIND_BY_NAME
from selfsup_motion_ros.sim.realism import render_rolling_shutter
from selfsup_motion_ros.sim.roads import wrap
from selfsup_motion_ros.sim.textures import noise, shade_faces

CONFIG = SimConfig()


def test_wrap_is_a_modulo_in_the_input_precision():
    x = np.array([-7.25, -3.0, -0.1, 0.0, 0.4, 2.999, 3.0, 10.5, 1234.5678], dtype=np.float32)
    got = wrap(x, 3.0)
    assert got.dtype == np.float32
    np.testing.assert_allclose(got, [1.75, 0.0, 2.9, 0.0, 0.4, 2.999, 0.0, 1.5, 1234.5678 - 411 * 3.0], atol=2e-4)
    assert np.all((got >= 0.0) & (got <= 3.0))
    y = np.linspace(-500.0, 500.0, 1001)
    np.testing.assert_allclose(wrap(y, 90.0), np.mod(y, 90.0), atol=1e-9)
    assert wrap(y, 90.0).dtype == np.float64


def test_planar_slab_test_hits_misses_and_entry_axis():
    # Unit cube (half size 0.5) at the origin of its frame; rays as columns.
    origin = np.array([[-5.0, -5.0, 0.0, 0.0, -2.0], [0.0, 0.0, 4.0, 0.0, -2.0], [0.0, 3.0, 0.2, 0.0, 0.0]])
    d = np.array([[1.0, 1.0, 0.0, 1.0, 1.0], [0.0, 0.0, -1.0, 0.0, 1.0], [0.0, 0.0, 0.0, 0.0, 0.0]])
    d[:, 4] /= math.sqrt(2.0)
    half = np.full((3, 5), 0.5)
    t, axis = ray_box_hits(origin, d, half)
    assert t[0] == pytest.approx(4.5) and axis[0] == 0  # enters through the -x face
    assert math.isinf(t[1])  # passes above the box
    assert t[2] == pytest.approx(3.5) and axis[2] == 1  # enters through the +y face
    assert math.isinf(t[3])  # starts inside
    assert t[4] == pytest.approx(1.5 * math.sqrt(2.0)) and axis[4] == 0  # through the edge: the first axis on ties


def _camera() -> Camera:
    return Camera(CONFIG.cameras[0], (96, 64), render_distance=100.0)


def _quad_buffers(cam: Camera, quads: list[np.ndarray], planes: np.ndarray, *, batched: bool):
    zbuf = np.zeros((cam.height, cam.width), dtype=np.float32)
    fbuf = np.full((cam.height, cam.width), -1, dtype=np.int32)
    uv = np.stack(quads)
    lo = np.maximum(np.floor(uv.min(axis=1)).astype(np.int64), 0)
    hi = np.minimum(np.ceil(uv.max(axis=1)).astype(np.int64) + 1, [cam.width, cam.height])
    if batched:
        cam._draw_small_faces(uv, lo, hi, planes, np.arange(len(quads)), zbuf, fbuf)
    else:
        for f in range(len(quads)):
            cam._draw_face(uv[f], lo[f], hi[f], planes[f], f, zbuf, fbuf)
    return zbuf, fbuf


def test_batched_small_faces_match_the_single_face_fill():
    cam = _camera()
    # A far quad (inverse depth 0.1 = 10 m) and a nearer tilted one (inverse depth growing with u) overlapping it.
    far = np.array([[10.0, 8.0], [40.0, 8.0], [40.0, 30.0], [10.0, 30.0]])
    near = np.array([[30.5, 20.2], [55.3, 14.8], [60.1, 40.6], [28.7, 44.4]])
    planes = np.array([[0.0, 0.0, 0.1], [0.002, 0.0, 0.1]], dtype=np.float32)
    z_batch, f_batch = _quad_buffers(cam, [far, near], planes, batched=True)
    z_fill, f_fill = _quad_buffers(cam, [far, near], planes, batched=False)
    assert (f_batch == 0).sum() > 400 and (f_batch == 1).sum() > 500
    # Coverage agrees but for pixel centres on the edges, where OpenCV's fill rule differs.
    assert np.mean(f_batch != f_fill) < 0.02
    both = (f_batch == f_fill) & (f_batch >= 0)
    np.testing.assert_allclose(z_batch[both], z_fill[both], rtol=1e-6)
    # Where both quads cover a pixel the nearer one (larger inverse depth) wins.
    assert f_batch[30, 35] == 1 and f_batch[12, 20] == 0 and f_batch[50, 80] == -1
    v, u = np.mgrid[0:cam.height, 0:cam.width]
    np.testing.assert_allclose(z_batch[f_batch == 1], 0.002 * u[f_batch == 1] + 0.1, rtol=1e-6)


def test_planar_face_shading_paints_building_windows():
    building = KIND_BY_NAME["building"].material
    faces = {"material": np.array([building], dtype=np.int32),
             "colour": np.array([[200.0], [190.0], [170.0]], dtype=np.float32),
             "light": np.array([1.0], dtype=np.float32), "height": np.array([20.0], dtype=np.float32),
             "is_top": np.array([False])}
    # Pixel 0 on a window (s mod 3 in [0.8, 2.2), t in a 1.7 m band above 1 m), pixel 1 on the wall between windows.
    s = np.array([1.5, 0.2], dtype=np.float32)
    t = np.array([1.5, 1.5], dtype=np.float32)
    depth = np.array([1e-3, 1e-3], dtype=np.float32)
    rgb = shade_faces(faces, np.zeros(2, dtype=np.int64), s, t, depth)
    assert rgb.shape == (3, 2) and rgb.dtype == np.float32
    # Base colour (window glass, wall) times the grain, blended towards the haze (almost none at 1 mm).
    grain = 1.0 + 0.16 / (1.0 + depth / 60.0) * noise(s, t, 16.0)
    w = 1.0 / (1.0 + depth / 350.0)
    base = np.array([[62.0, 200.0], [74.0, 190.0], [92.0, 170.0]])
    haze = np.array([[176.0], [186.0], [196.0]])
    np.testing.assert_allclose(rgb, base * grain * w + haze * (1.0 - w), rtol=1e-5)


def test_colour_write_out_clips_and_keeps_other_pixels():
    planes = np.full((3, 6), 7, dtype=np.uint8)
    where = np.array([False, True, False, True, True, False])
    rgb = np.array([[300.0, -4.0, 12.7], [0.0, 255.0, 128.2], [1.0, 2.0, 3.0]], dtype=np.float32)
    _put(planes, where, rgb)
    np.testing.assert_array_equal(planes, [[7, 255, 7, 0, 12, 7], [7, 0, 7, 255, 128, 7], [7, 1, 7, 2, 3, 7]])


def _street_scene():
    from selfsup_motion_ros.sim.scene import _init_worker, generate_world  # the ground raster, as a worker builds
    from selfsup_motion_ros.sim.rig import Rig
    config = dataclasses.replace(CONFIG, resolution=(160, 90))
    world, rig = generate_world(config, seed=5, duration_s=2.0), Rig(config)
    _init_worker(world, rig)
    return world, rig


def test_bands_of_rows_stacked_are_the_whole_image():
    world, rig = _street_scene()
    for camera in rig.cameras.values():
        whole = camera.render(world, 1.0, buffers=False).image
        for bands in (3, 90):  # a per-row readout included
            stacked = render_rolling_shutter(camera, world, 1.0, readout_s=1e-12, bands=bands)
            differs = np.abs(whole.astype(np.int16) - stacked).max(axis=-1) > 0
            assert differs.mean() < 0.002  # a few face edges rasterised a pixel apart, the rest the same
        band = camera.band(30, 60)
        assert band.height == 30 and camera.band(30, 60) is band  # made once
        np.testing.assert_allclose(band.K[1, 2], camera.K[1, 2] - 30)


def test_a_rolling_shutter_band_is_rendered_at_its_rows_time():
    world, rig = _street_scene()
    camera = rig.cameras[CONFIG.cameras[1].name]
    readout = 0.2  # long, so the bottom band sees a visibly later scene
    image = render_rolling_shutter(camera, world, 1.0, readout_s=readout, bands=2)
    bottom_time = 1.0 + readout * ((45 + 89) / 2 / 89 - 0.5)
    np.testing.assert_array_equal(image[45:], camera.band(45, 90).render(world, bottom_time, buffers=False).image)
    assert not np.array_equal(image[45:], camera.render(world, 1.0, buffers=False).image[45:])


def test_camera_rows_outside_the_image_are_refused():
    with pytest.raises(ValueError, match="camera rows"):
        Camera(CONFIG.cameras[0], (96, 64), render_distance=100.0, rows=(10, 70))
    with pytest.raises(ValueError, match="camera rows"):
        Camera(CONFIG.cameras[0], (96, 64), render_distance=100.0, rows=(20, 20))
    with pytest.raises(ValueError, match="a band of a band"):
        _camera().band(0, 32).band(0, 16)
