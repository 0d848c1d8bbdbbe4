"""Pinhole cameras: z-buffer rasterisation of the box faces, ray-cast ground, procedural textures.

Per face: back-face and frustum culling (vectorised over all faces), near-plane clipping, then the face's coverage
mask inside its pixel bounding box (OpenCV's convex polygon fill) and its exact inverse depth, which is affine in the
pixel coordinates for a plane, tested against the z-buffer. Faces with small bounding boxes are z-tested all together
with edge functions, one vectorised pass. The ground's inverse depth is ray-cast on a coarse pixel grid and
interpolated (exact for a planar patch). Shading is vectorised over all pixels at once, with colours planar (3, P) so
that every operation runs along the pixels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from selfsup_motion_ros.core.types import CameraCalibration
from selfsup_motion_ros.sim.boxes import FACE_NORMALS, FACES, box_corners, box_rotations
from selfsup_motion_ros.sim.config import CameraConfig
from selfsup_motion_ros.sim.textures import SKY, shade_faces, shade_ground
from selfsup_motion_ros.sim.world import GROUND_ID, NO_HIT_ID, World

_NEAR = 0.1  # m, near clipping plane
_SHIFT = 4  # fractional bits of polygon vertices handed to OpenCV
_SUN = np.array([0.45, 0.3, 0.84]) / np.linalg.norm([0.45, 0.3, 0.84])  # direction to the sun in map
_GROUND_MAX_DEPTH = 1000.0  # m: the ground is drawn to the horizon
# Per-face axis pairs (along, up) in the box frame: side faces use a horizontal axis and z, top/bottom x and y.
_FACE_AXES = np.array([[1, 2], [1, 2], [0, 2], [0, 2], [0, 1], [0, 1]])
_BATCH_AREA = 1500  # px: faces with a smaller bounding box are z-tested together in one vectorised pass


def intrinsics(fov: float, resolution: tuple[int, int]) -> np.ndarray:
    """(3, 3) K of a centred pinhole with horizontal field of view ``fov`` [rad] at (width, height) pixels."""
    width, height = resolution
    if not 0 < fov < math.pi:
        raise ValueError(f"camera fov must be in (0, pi) rad, got {fov!r}")
    f = (width / 2) / math.tan(fov / 2)
    return np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])


def calibration(config: CameraConfig, resolution: tuple[int, int],
                D: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)) -> CameraCalibration:
    """CameraCalibration of a simulated camera, in its optical frame: plumb_bob distortion ``D`` (k1, k2, p1, p2,
    k3; zero = rectified images), P the rectified pinhole K."""
    K = intrinsics(config.fov, resolution)
    P = np.hstack([K, np.zeros((3, 1))])
    return CameraCalibration(camera=config.name, frame_id=config.frame_id, width=resolution[0], height=resolution[1],
                             K=K, D=np.asarray(D, np.float64), distortion_model="plumb_bob", P=P)


@dataclass
class Rendering:
    """One rendered image.

    Attributes:
        image: (H, W, 3) uint8 RGB.
        instance: (H, W) int32 object index per pixel (``World.instance_id``), GROUND_ID or NO_HIT_ID (sky);
            None when rendered without buffers.
        depth: (H, W) float32 depth along the optical axis [m], inf for the sky; None without buffers.
    """

    image: np.ndarray
    instance: np.ndarray | None
    depth: np.ndarray | None


def _coarse_step(width: int, height: int) -> int:
    return next(s for s in (10, 9, 8, 6, 5, 4, 3, 2, 1) if width % s == 0 and height % s == 0)


def _put(planes: np.ndarray, where: np.ndarray, rgb: np.ndarray) -> None:
    """Write planar (3, P) float colours, clipped to [0, 255], at the P pixels set in the (H * W,) bool mask of
    (3, H * W) uint8 planes."""
    values = np.clip(rgb, 0.0, 255.0, out=rgb).astype(np.uint8)
    for plane, channel in zip(planes, values):
        plane[where] = channel


def _clip_near(poly: np.ndarray) -> np.ndarray:
    """Sutherland-Hodgman clip of a convex (k, 3) polygon in the camera frame to z >= _NEAR."""
    out = []
    for i in range(len(poly)):
        a, b = poly[i], poly[(i + 1) % len(poly)]
        a_in, b_in = a[2] >= _NEAR, b[2] >= _NEAR
        if a_in:
            out.append(a)
        if a_in != b_in:
            out.append(a + (b - a) * ((_NEAR - a[2]) / (b[2] - a[2])))
    return np.array(out).reshape(-1, 3)


class Camera:
    """Renderer of one camera at a fixed resolution."""

    def __init__(self, config: CameraConfig, resolution: tuple[int, int], *, render_distance: float,
                 rows: tuple[int, int] | None = None) -> None:
        """``rows`` (top, bottom): render only those rows [top, bottom) of the (width, height) image, as a band of a
        rolling-shutter frame; the ground is still ray-cast on the whole image's coarse grid, so bands stacked
        give the whole image's ground."""
        self.config = config
        self.width, full_height = resolution
        top, bottom = (0, full_height) if rows is None else rows
        if not 0 <= top < bottom <= full_height:
            raise ValueError(f"camera rows must satisfy 0 <= top < bottom <= {full_height}, got {rows!r}")
        self.height, self._rows, self._full_height = bottom - top, (top, bottom), full_height
        full_K = intrinsics(config.fov, resolution)
        self.K = full_K.copy()
        self.K[1, 2] -= top  # the band's row 0 is the image's row top
        self.K_inv = np.linalg.inv(self.K)
        self.T_base_cam = config.T_base_optical()
        self.render_distance = render_distance
        self._u = np.arange(self.width, dtype=np.float32)
        self._v = np.arange(self.height, dtype=np.float32)
        self._flat_u = np.tile(self._u, self.height)
        self._flat_v = np.repeat(self._v, self.width)
        self._scratch = np.zeros((self.height, self.width), dtype=np.uint8)  # coverage mask, all 0 between faces
        self._step = _coarse_step(self.width, full_height)
        off = (self._step - 1) / 2
        cu, cv = np.meshgrid(np.arange(self.width // self._step) * self._step + off,
                             np.arange(full_height // self._step) * self._step + off)
        # Rays with unit optical-axis component: the distance along them is the depth.
        self._coarse_rays = np.stack([cu.ravel(), cv.ravel(), np.ones(cu.size)], axis=1) @ np.linalg.inv(full_K).T
        self._coarse_shape = cu.shape
        fx, fy, cx, cy = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]
        # Inward unit normals (4, 3) of the frustum's side planes through the outer pixel edges (camera frame).
        sides = np.array([[fx, 0.0, cx + 0.5], [-fx, 0.0, self.width - 0.5 - cx],
                          [0.0, fy, cy + 0.5], [0.0, -fy, self.height - 0.5 - cy]])
        self._frustum_normals = sides / np.linalg.norm(sides, axis=1, keepdims=True)
        self._bands: dict[tuple[int, int], Camera] = {}

    def band(self, top: int, bottom: int) -> "Camera":
        """This camera rendering only rows [top, bottom) of its image (made once per band)."""
        if self._rows != (0, self._full_height):
            raise ValueError(f"a band of a band is not made; this camera renders rows {self._rows}")
        if (top, bottom) not in self._bands:
            self._bands[top, bottom] = Camera(self.config, (self.width, self._full_height),
                                              render_distance=self.render_distance, rows=(top, bottom))
        return self._bands[top, bottom]

    def render(self, world: World, t: float, *, buffers: bool = True) -> Rendering:
        """Image of the world at scene time t [s]; with ``buffers`` also its instance buffer and depth."""
        T_map_cam = world.ego_pose(t) @ self.T_base_cam
        rot, origin = T_map_cam[:3, :3], T_map_cam[:3, 3]
        zbuf = np.zeros((self.height, self.width), dtype=np.float32)  # inverse depth; 0 = nothing yet
        fbuf = np.full((self.height, self.width), -1, dtype=np.int32)
        faces = self._rasterise(world, t, rot, origin, zbuf, fbuf)
        ground_inv = self._ground_inverse_depth(world, rot, origin)
        ground = ground_inv > zbuf
        np.copyto(fbuf, -1, where=ground)
        np.copyto(zbuf, ground_inv, where=ground)
        flat_f, flat_z = fbuf.ravel(), zbuf.ravel()
        # Colour planes (3, H * W), shaded planar: per-pixel arithmetic then runs along long contiguous rows.
        # Pixels are selected by boolean masks, whose gathers and scatters are much cheaper than index lists'.
        planes = np.empty((3, self.height * self.width), dtype=np.uint8)
        planes[:] = SKY.astype(np.uint8)[:, None]
        on_face = flat_f >= 0
        on_ground = ground.ravel()
        face_of = flat_f[on_face]
        if len(face_of):
            _put(planes, on_face, self._shade_faces(faces, face_of, on_face, 1.0 / flat_z[on_face]))
        if on_ground.any():
            _put(planes, on_ground, self._shade_ground(world, rot, origin, on_ground, 1.0 / flat_z[on_ground]))
        image = cv2.merge([p.reshape(self.height, self.width) for p in planes])
        if not buffers:
            return Rendering(image=image, instance=None, depth=None)
        instance = np.full(self.height * self.width, NO_HIT_ID, dtype=np.int32)
        instance[on_face] = faces["obj"].take(face_of)
        instance[on_ground] = GROUND_ID
        with np.errstate(divide="ignore"):
            depth = np.where(zbuf > 0, 1.0 / zbuf, np.float32(np.inf))
        return Rendering(image=image, instance=instance.reshape(self.height, self.width), depth=depth)

    def _pixel_uv(self, where: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """float32 column u and row v of the pixels set in the (H * W,) bool mask."""
        return self._flat_u[where], self._flat_v[where]

    def _shade_ground(self, world: World, rot: np.ndarray, origin: np.ndarray, where: np.ndarray,
                      depth: np.ndarray) -> np.ndarray:
        u, v = self._pixel_uv(where)
        M = (rot @ self.K_inv).astype(np.float32)  # pixel (u, v, 1) -> map direction with unit depth
        x = np.float32(origin[0]) + depth * (M[0, 0] * u + M[0, 1] * v + M[0, 2])
        y = np.float32(origin[1]) + depth * (M[1, 0] * u + M[1, 1] * v + M[1, 2])
        kind = world.roads.surface(x, y)
        return shade_ground(kind, x, y, depth)

    def _rasterise(self, world: World, t: float, rot: np.ndarray, origin: np.ndarray, zbuf: np.ndarray,
                   fbuf: np.ndarray) -> dict[str, np.ndarray]:
        """Draw every visible box face into the z-buffer; returns the per-face table of the drawn faces."""
        boxes = world.boxes_at(t, include_ego=False)
        # Bounding spheres against the render distance and the view frustum: most boxes go before any face work.
        radius = np.linalg.norm(boxes.size, axis=1) / 2
        centre = (boxes.centre - origin) @ rot
        keep = (np.linalg.norm(boxes.centre[:, :2] - origin[:2], axis=1) < self.render_distance + radius) \
            & (centre[:, 2] > _NEAR - radius) & (centre @ self._frustum_normals.T > -radius[:, None]).all(axis=1)
        boxes = boxes.select(keep)
        corners = (box_corners(boxes) - origin) @ rot  # (N, 8, 3) camera frame
        box_rot = box_rotations(boxes.yaw)
        axes_cam = np.einsum("ji,njk->nki", rot, box_rot)  # (N, 3 box axes, 3) in camera frame
        normals = np.einsum("fk,nkc->nfc", FACE_NORMALS, axes_cam)  # (N, 6, 3)
        polys = corners[:, FACES]  # (N, 6, 4, 3)
        plane_d = np.einsum("nfc,nfc->nf", normals, polys[:, :, 0])
        fx, fy, cx, cy = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]
        x, y, z = polys[..., 0], polys[..., 1], polys[..., 2]
        outside = ((z < _NEAR).all(-1) | (z > self.render_distance).all(-1)
                   | (fx * x + (cx + 0.5) * z < 0).all(-1) | (fx * x + (cx - self.width + 0.5) * z > 0).all(-1)
                   | (fy * y + (cy + 0.5) * z < 0).all(-1) | (fy * y + (cy - self.height + 0.5) * z > 0).all(-1))
        box_i, face_i = np.nonzero((plane_d < -1e-9) & ~outside)
        table = self._face_table(world, boxes, box_i, face_i, corners, axes_cam, normals, plane_d, rot)
        drawn = polys[box_i, face_i]  # (F, 4, 3)
        clipped = (drawn[..., 2] < _NEAR).any(axis=1)
        # Faces crossing the near plane are projected after clipping, below; give them a harmless depth here.
        uv = self._project(np.where(clipped[:, None, None], 1.0, drawn))
        lo = np.floor(uv.min(axis=1)).astype(np.int64)
        hi = np.ceil(uv.max(axis=1)).astype(np.int64) + 1
        planes = table["inv_depth"].astype(np.float32)
        top = self._rows[0]  # the area within the whole image, so that a band draws each face as the image does
        area = np.prod(np.clip(np.minimum(hi, [self.width, self._full_height - top]) - np.maximum(lo, [0, -top]),
                               0, None), axis=1)
        lo = np.maximum(lo, 0)
        hi = np.minimum(hi, [self.width, self.height])
        small = ~clipped & (area <= _BATCH_AREA)
        for f in np.flatnonzero(~clipped & ~small):
            self._draw_face(uv[f], lo[f], hi[f], planes[f], f, zbuf, fbuf)
        for f in np.flatnonzero(clipped):
            poly = _clip_near(drawn[f])
            if len(poly) >= 3:
                puv = self._project(poly[None])[0]
                self._draw_face(puv, np.floor(puv.min(axis=0)).astype(np.int64),
                                np.ceil(puv.max(axis=0)).astype(np.int64) + 1, planes[f], f, zbuf, fbuf)
        self._draw_small_faces(uv[small], lo[small], hi[small], planes[small], np.flatnonzero(small), zbuf, fbuf)
        return table

    def _draw_small_faces(self, uv: np.ndarray, lo: np.ndarray, hi: np.ndarray, planes: np.ndarray,
                          ids: np.ndarray, zbuf: np.ndarray, fbuf: np.ndarray) -> None:
        """Z-test many small quads at once: (F, 4, 2) pixel vertices, clipped bounding boxes [lo, hi) (F, 2),
        inverse-depth planes (F, 3), face ids (F,). Pixel centres inside all four edges are covered: per face and
        bounding-box row the covered span of columns follows from the edges, so only covered pixels are made."""
        size = np.clip(hi - lo, 0, None)
        local = uv - lo[:, None, :]  # bounding-box coordinates
        edge = np.roll(local, -1, axis=1) - local
        # Edge functions a col + b row + c (F, 4), signed so that the inside is where all four are >= 0.
        a, b = -edge[..., 1], edge[..., 0]
        c = edge[..., 1] * local[..., 0] - edge[..., 0] * local[..., 1]
        mean = local.mean(axis=1)
        sign = np.sign((a * mean[:, None, 0] + b * mean[:, None, 1] + c).sum(axis=1))
        # Planar (4 edges, Q rows of all faces) from here: the reductions over the edges run along the rows.
        a, b, c = (np.ascontiguousarray((x * sign[:, None]).T) for x in (a, b, c))
        rows = np.where(sign != 0, size[:, 1], 0)
        face = np.repeat(np.arange(len(ids)), rows)
        row = np.arange(len(face)) - np.repeat(np.cumsum(rows) - rows, rows)
        slope = a[:, face]
        offset = b[:, face] * row + c[:, face]  # (4, Q): inside where slope * col + offset >= 0
        with np.errstate(divide="ignore", invalid="ignore"):
            bound = -offset / slope
        first = np.where(slope > 0, bound, -np.inf).max(axis=0)
        last = np.where(slope < 0, bound, np.inf).min(axis=0)
        blocked = ((slope == 0) & (offset < 0)).any(axis=0)
        width = size[:, 0].take(face)
        c0 = np.maximum(np.ceil(np.clip(first, -1.0, width)).astype(np.int64), 0)
        c1 = np.minimum(np.floor(np.clip(last, -1.0, width)).astype(np.int64), width - 1)
        counts = np.where(blocked, 0, np.clip(c1 - c0 + 1, 0, None))
        if counts.sum() == 0:
            return
        # Per row of a face: its first pixel (flat index) and face; per pixel the offset along its span.
        start = (lo[:, 1].take(face) + row) * self.width + lo[:, 0].take(face) + c0
        span = np.repeat(np.arange(len(face)), counts)
        pix = start.take(span) + np.arange(len(span)) - np.repeat(np.cumsum(counts) - counts, counts)
        f = face.take(span)
        u = (pix % self.width).astype(np.float32)
        v = (pix // self.width).astype(np.float32)
        plane = planes.astype(np.float32)
        inv = plane[:, 0].take(f) * u + plane[:, 1].take(f) * v + plane[:, 2].take(f)
        zflat = zbuf.reshape(-1)
        np.maximum.at(zflat, pix, inv)
        win = inv == zflat.take(pix)
        fbuf.reshape(-1)[pix[win]] = ids.take(f[win])

    def _project(self, points: np.ndarray) -> np.ndarray:
        """(..., 2) pixel coordinates of (..., 3) camera-frame points in front of the camera."""
        return points[..., :2] / points[..., 2:3] * [self.K[0, 0], self.K[1, 1]] + [self.K[0, 2], self.K[1, 2]]

    def _face_table(self, world: World, boxes, box_i: np.ndarray, face_i: np.ndarray, corners: np.ndarray,
                    axes_cam: np.ndarray, normals: np.ndarray, plane_d: np.ndarray,
                    rot: np.ndarray) -> dict[str, np.ndarray]:
        """Per drawn face: inverse-depth plane, texture-coordinate planes, object, material, colour, shading."""
        n = normals[box_i, face_i]
        inv_depth = (n @ self.K_inv) / plane_d[box_i, face_i][:, None]  # 1/z = inv_depth . (u, v, 1)
        ax = _FACE_AXES[face_i]
        e1 = axes_cam[box_i, ax[:, 0]]
        e2 = axes_cam[box_i, ax[:, 1]]
        # Texture origin: the face's minimum corner along both axes (the box centre minus half sizes).
        centre = corners[box_i].mean(axis=1)
        half = boxes.size[box_i] / 2
        h1 = np.take_along_axis(half, ax[:, :1], axis=1)[:, 0]
        h2 = np.take_along_axis(half, ax[:, 1:], axis=1)[:, 0]
        tex_origin = centre - h1[:, None] * e1 - h2[:, None] * e2
        obj = boxes.index[box_i]
        normal_map = n @ rot.T
        s_plane, t_plane = e1 @ self.K_inv, e2 @ self.K_inv
        f32 = np.float32
        s_offset = np.einsum("ij,ij->i", e1, tex_origin) - (obj % 97) * 3.7
        t_offset = np.einsum("ij,ij->i", e2, tex_origin)
        # "st": per face the s plane and offset, then the t plane and offset: s = depth * (s0 u + s1 v + s2) - off.
        return {"inv_depth": inv_depth, "obj": obj.astype(np.int32), "is_top": face_i >= 4,
                "material": world.material[obj].astype(np.int32),
                "colour": np.ascontiguousarray(world.colour[obj].T, dtype=f32),
                "st": np.column_stack([s_plane, s_offset, t_plane, t_offset]).astype(f32),
                "light": (0.62 + 0.38 * np.clip(normal_map @ _SUN, 0, 1)).astype(f32),
                "height": boxes.size[box_i, 2].astype(f32)}

    def _draw_face(self, uv: np.ndarray, lo: np.ndarray, hi: np.ndarray, plane: np.ndarray, f: int,
                   zbuf: np.ndarray, fbuf: np.ndarray) -> None:
        """Z-test one convex face of (k, 2) pixel vertices within its bounding box [lo, hi) and draw it as f."""
        u0, v0 = max(int(lo[0]), 0), max(int(lo[1]), 0)
        u1, v1 = min(int(hi[0]), self.width), min(int(hi[1]), self.height)
        if u1 <= u0 or v1 <= v0:
            return
        mask = self._scratch[v0:v1, u0:u1]
        pts = np.round((uv - [u0, v0]) * (1 << _SHIFT)).astype(np.int32)
        cv2.fillConvexPoly(mask, pts, 1, lineType=cv2.LINE_8, shift=_SHIFT)
        inv = (plane[0] * self._u[u0:u1])[None, :] + (plane[1] * self._v[v0:v1] + plane[2])[:, None]
        zs = zbuf[v0:v1, u0:u1]
        update = mask.view(bool) & (inv > zs)
        np.copyto(zs, inv, where=update)
        np.copyto(fbuf[v0:v1, u0:u1], f, where=update)
        mask[:] = 0

    def _ground_inverse_depth(self, world: World, rot: np.ndarray, origin: np.ndarray) -> np.ndarray:
        """(H, W) inverse depth of the ground (0 where the ray misses it), ray-cast coarsely and interpolated."""
        dirs = self._coarse_rays @ rot.T
        depth = world.terrain.long_waves().intersect(origin, dirs, max_t=_GROUND_MAX_DEPTH, steps=3, tolerance=0.2)
        inv = np.where(np.isfinite(depth), 1.0 / depth, 0.0).reshape(self._coarse_shape).astype(np.float32)
        if self._step > 1:
            inv = cv2.resize(inv, (self.width, self._full_height), interpolation=cv2.INTER_LINEAR)
        top, bottom = self._rows
        return inv[top:bottom]

    def _shade_faces(self, faces: dict[str, np.ndarray], f: np.ndarray, where: np.ndarray,
                     depth: np.ndarray) -> np.ndarray:
        u, v = self._pixel_uv(where)
        # One gather of each pixel's (8,) row of texture planes; the columns are then read strided.
        st = faces["st"].take(f, axis=0)
        s = depth * (st[:, 0] * u + st[:, 1] * v + st[:, 2])
        s -= st[:, 3]
        t = depth * (st[:, 4] * u + st[:, 5] * v + st[:, 6])
        t -= st[:, 7]
        return shade_faces(faces, f, s, t, depth)
