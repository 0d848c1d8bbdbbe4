"""Procedural surface appearance for the cameras.

Every colour is a function of the surface's own coordinates: (s, t) metres along a box face (t up from the box
bottom on side faces) or map (x, y) on the ground. Texture therefore moves rigidly with its object, which is what
optical flow needs to track. Noise comes from one fixed tileable table, so images depend only on the world.
All per-pixel arrays are float32; colours are planar (3, P), so that every operation runs along the pixels.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from selfsup_motion_ros.sim.materials import KIND_BY_NAME
from selfsup_motion_ros.sim.roads import ASPHALT, LAWN, SIDEWALK, WHITE_PAINT, YELLOW_PAINT, wrap

SKY = np.array([186, 207, 230], dtype=np.float32)
_HAZE = np.array([176, 186, 196], dtype=np.float32)
_HAZE_DISTANCE = 350.0  # m: haze takes half of the colour at this depth
_DETAIL_DISTANCE = 60.0  # m: fine grain halves at this depth (farther it would only alias)
_NOISE_SIZE = 256
_SKIN = (205, 165, 135)


def _noise_table(seed: int, octaves: tuple[tuple[float, float], ...]) -> np.ndarray:
    """(256 * 256,) float32 tileable noise, zero mean, unit std, flattened row-major: a sum of (weight, blur)
    octaves, each white noise under a Gaussian blur of ``blur`` cells applied in Fourier space (hence tileable)."""
    rng = np.random.default_rng(seed)
    f = np.fft.fftfreq(_NOISE_SIZE)
    fx, fy = np.meshgrid(f, f)
    out = np.zeros((_NOISE_SIZE, _NOISE_SIZE))
    for weight, blur in octaves:
        white = rng.standard_normal((_NOISE_SIZE, _NOISE_SIZE))
        layer = np.real(np.fft.ifft2(np.fft.fft2(white) * np.exp(-2.0 * np.pi ** 2 * blur ** 2 * (fx ** 2 + fy ** 2))))
        out += weight * layer / layer.std()
    return ((out - out.mean()) / out.std()).astype(np.float32).ravel()


# Grain of a few cells plus blotches of ~10 cells in one table, so that one lookup gives both.
NOISE = _noise_table(7, ((0.6, 1.2), (1.0, 6.0)))
_MASK = _NOISE_SIZE - 1


def noise(s: np.ndarray, t: np.ndarray, per_metre: float) -> np.ndarray:
    """Tileable noise (unit std) at surface coordinates s, t [m], ``per_metre`` table cells per metre."""
    i = (t * np.float32(per_metre)).astype(np.int32)
    j = (s * np.float32(per_metre)).astype(np.int32)
    i &= _MASK
    i <<= 8
    j &= _MASK
    i |= j
    return NOISE.take(i)


def _detail(s: np.ndarray, t: np.ndarray, depth: np.ndarray, amount: float | np.ndarray,
            per_metre: float) -> np.ndarray:
    """Multiplicative brightness variation of about ``amount`` (scalar or per pixel) that fades with depth [m]."""
    fade = amount / (1.0 + depth * np.float32(1.0 / _DETAIL_DISTANCE))
    fade *= noise(s, t, per_metre)
    fade += np.float32(1.0)
    return fade


def _band(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    return (x >= lo) & (x < hi)


class _Canvas:
    """The planar (3, P) colours of all face pixels, painted through one material's pixels ``idx`` (n,): patterns
    write only the pixels they change, so the material's colours are never gathered and scattered back whole."""

    def __init__(self, rgb: np.ndarray, idx: np.ndarray) -> None:
        self.rgb, self.idx = rgb, idx

    def paint(self, where: np.ndarray, colour: tuple[int, int, int], mix: float = 1.0) -> None:
        """Paint the material's pixels where the (n,) mask is set, blended ``mix`` over the old colour."""
        pix = self.idx[where]
        for channel, value in zip(self.rgb, colour):
            if mix >= 1.0:
                channel[pix] = value
            else:
                channel[pix] = channel.take(pix) * np.float32(1 - mix) + np.float32(mix * value)

    def scale(self, factor: np.ndarray) -> None:
        """Multiply the material's colours by the (n,) brightness factor."""
        for channel in self.rgb:
            channel[self.idx] = channel.take(self.idx) * factor


def _building(canvas, s, t, rel, top):
    window = ~top & (t > 1.0) & (wrap(t - np.float32(1.0), 3.2) < 1.7) & _band(wrap(s, 3.0), 0.8, 2.2)
    canvas.paint(window, (62, 74, 92))
    canvas.paint(top, (112, 110, 108))


def _car(canvas, s, t, rel, top):
    canvas.paint(~top & (t < 0.4), (28, 28, 30))
    canvas.paint(~top & _band(rel(), 0.62, 0.92), (40, 48, 60))


def _big_vehicle(canvas, s, t, rel, top):
    canvas.paint(~top & (t < 0.5), (28, 28, 30))
    canvas.paint(~top & _band(rel(), 0.55, 0.85) & _band(wrap(s, 2.0), 0.2, 1.8), (45, 55, 70))


def _pedestrian(canvas, s, t, rel, top):
    r = rel()
    canvas.paint(r < 0.47, (45, 48, 60), 0.85)
    canvas.paint(r >= 0.86, _SKIN)


def _cyclist(canvas, s, t, rel, top):
    r = rel()
    canvas.paint(~top & (r < 0.5), (35, 35, 38), 0.8)
    canvas.paint(r >= 0.88, _SKIN)


def _cone(canvas, s, t, rel, top):
    canvas.paint(_band(rel(), 0.45, 0.65), (240, 240, 240))


def _barrier(canvas, s, t, rel, top):
    canvas.paint(~top & (wrap(s, 0.8) < 0.4) & (rel() > 0.5), (200, 50, 40))


def _foliage(canvas, s, t, rel, top):
    canvas.scale(1.0 + np.float32(0.35) * noise(s * np.float32(1.3), t * np.float32(1.3), 6.0))


# A pattern paints a material's pixels on a _Canvas from their s, t [m], a callable giving t / box height, and is_top.
_Pattern = Callable[[_Canvas, np.ndarray, np.ndarray, Callable[[], np.ndarray], np.ndarray], None]
_PATTERNS: dict[int, _Pattern] = {KIND_BY_NAME[name].material: fn for name, fn in (
    ("building", _building), ("car", _car), ("ego", _car), ("truck", _big_vehicle), ("bus", _big_vehicle),
    ("pedestrian", _pedestrian), ("cyclist", _cyclist), ("cone", _cone), ("barrier", _barrier),
    ("foliage", _foliage))}


def shade_faces(faces: dict[str, np.ndarray], face: np.ndarray, s: np.ndarray, t: np.ndarray,
                depth: np.ndarray) -> np.ndarray:
    """Planar RGB float32 (3, P) of P box-face pixels, hazy with depth.

    Args:
        faces: per-face table of F faces: "material" (F,) kind index (materials.KINDS), "colour" (3, F) float32
            planar base colour, "light" (F,) float32 brightness under the sun, "height" (F,) box height [m],
            "is_top" (F,) bool top/bottom face.
        face: (P,) row of each pixel in the table.
        s, t: (P,) face coordinates [m]; depth: (P,) distance along the optical axis [m].
    """
    material = faces["material"].take(face)
    rgb = faces["colour"].take(face, axis=1)
    for mat in np.unique(faces["material"]):
        pattern = _PATTERNS.get(int(mat))
        if pattern is None:
            continue
        idx = np.flatnonzero(material == mat)
        if len(idx) == 0:
            continue
        sub = face.take(idx)
        ts = t.take(idx)
        pattern(_Canvas(rgb, idx), s.take(idx), ts, lambda: ts / faces["height"].take(sub), faces["is_top"].take(sub))
    return _hazy(rgb, faces["light"].take(face) * _detail(s, t, depth, np.float32(0.16), 16.0), depth)


_GROUND_RGB = np.zeros((3, 5), dtype=np.float32)  # planar: channel x surface kind
for _kind, _rgb in ((ASPHALT, (92, 92, 96)), (SIDEWALK, (164, 160, 152)), (LAWN, (92, 128, 62)),
                    (WHITE_PAINT, (232, 232, 226)), (YELLOW_PAINT, (222, 182, 52))):
    _GROUND_RGB[:, _kind] = _rgb
_GROUND_DETAIL = np.array([0.16, 0.12, 0.3, 0.05, 0.05], dtype=np.float32)


def shade_ground(kind: np.ndarray, x: np.ndarray, y: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """Planar RGB float32 (3, P) of P ground pixels of surface ``kind`` (roads.ASPHALT, ...) at map x, y [m],
    hazy."""
    factor = _detail(x, y, depth, _GROUND_DETAIL.take(kind), 20.0)
    sidewalk = np.flatnonzero(kind == SIDEWALK)
    xs, ys = x.take(sidewalk), y.take(sidewalk)
    joints = (wrap(xs, 1.2) < 0.05) | (wrap(ys, 1.2) < 0.05)
    factor[sidewalk[joints]] *= 0.8
    return _hazy(_GROUND_RGB.take(kind, axis=1), factor, depth)


def _hazy(rgb: np.ndarray, brightness: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """Planar (3, P) colours times (P,) brightness, blended towards the haze colour with depth (P,) [m]."""
    w = 1.0 / (1.0 + depth * np.float32(1.0 / _HAZE_DISTANCE))
    brightness *= w
    rgb *= brightness
    w -= np.float32(1.0)  # -(1 - w)
    for channel, haze in zip(rgb, _HAZE):
        channel -= haze * w
    return rgb
