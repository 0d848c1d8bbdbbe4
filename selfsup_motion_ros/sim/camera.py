"""Pinhole cameras: z-buffer rasterisation of the box faces, ray-cast ground, procedural textures.

Per face: back-face and frustum culling (vectorised over all faces), near-plane clipping, then the face's coverage
mask inside its pixel bounding box (OpenCV's convex polygon fill) and its exact inverse depth, which is affine in the
pixel coordinates for a plane, tested against the z-buffer. The ground's inverse depth is ray-cast on a coarse pixel
grid and interpolated (exact for a planar patch). Shading is vectorised over all pixels at once.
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
_BATCH_AREA = 600  # px: faces with a smaller bounding box are z-tested together in one vectorised pass


def intrinsics(fov: float, resolution: tuple[int, int]) -> np.ndarray:
    """(3, 3) K of a centred pinhole with horizontal field of view ``fov`` [rad] at (width, height) pixels."""
    width, height = resolution
    if not 0 < fov < math.pi:
        raise ValueError(f"camera fov must be in (0, pi) rad, got {fov!r}")
    f = (width / 2) / math.tan(fov / 2)
    return np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])


def calibration(config: CameraConfig, resolution: tuple[int, int]) -> CameraCalibration:
    """CameraCalibration (rectified, no distortion) of a simulated camera; frame_id = the camera name."""
    K = intrinsics(config.fov, resolution)
    P = np.hstack([K, np.zeros((3, 1))])
    return CameraCalibration(camera=config.name, frame_id=config.name, width=resolution[0], height=resolution[1],
                             K=K, D=np.zeros(5), distortion_model="plumb_bob", P=P)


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


def _put(planes: np.ndarray, pix: np.ndarray, rgb: np.ndarray) -> None:
    """Write planar (3, P) float colours, clipped to 255, at flat pixel indices pix (P,) of (3, H * W) planes."""
    values = np.minimum(rgb, np.float32(255.0), out=rgb).astype(np.uint8)
    for plane, channel in zip(planes, values):
        plane[pix] = channel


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

    def __init__(self, config: CameraConfig, resolution: tuple[int, int], *, render_distance: float) -> None:
        self.config = config
        self.width, self.height = resolution
        self.K = intrinsics(config.fov, resolution)
        self.K_inv = np.linalg.inv(self.K)
        self.T_base_cam = config.T_base_optical()
        self.render_distance = render_distance
        self._u = np.arange(self.width, dtype=np.float32)
        self._v = np.arange(self.height, dtype=np.float32)
        self._flat_u = np.tile(self._u, self.height)
        self._flat_v = np.repeat(self._v, self.width)
        self._scratch = np.zeros((self.height, self.width), dtype=np.uint8)  # coverage mask, all 0 between faces
        self._step = _coarse_step(self.width, self.height)
        off = (self._step - 1) / 2
        cu, cv = np.meshgrid(np.arange(self.width // self._step) * self._step + off,
                             np.arange(self.height // self._step) * self._step + off)
        # Rays with unit optical-axis component: the distance along them is the depth.
        self._coarse_rays = np.stack([cu.ravel(), cv.ravel(), np.ones(cu.size)], axis=1) @ self.K_inv.T
        self._coarse_shape = cu.shape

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
        planes = np.empty((3, self.height * self.width), dtype=np.uint8)
        planes[:] = SKY.astype(np.uint8)[:, None]
        on_face = np.flatnonzero(flat_f >= 0)
        on_ground = np.flatnonzero(ground)
        face_of = flat_f.take(on_face)
        if len(on_face):
            _put(planes, on_face, self._shade_faces(world, faces, face_of, on_face, 1.0 / flat_z.take(on_face)))
        if len(on_ground):
            _put(planes, on_ground, self._shade_ground(world, rot, origin, on_ground, 1.0 / flat_z.take(on_ground)))
        image = cv2.merge([p.reshape(self.height, self.width) for p in planes])
        if not buffers:
            return Rendering(image=image, instance=None, depth=None)
        instance = np.full(self.height * self.width, NO_HIT_ID, dtype=np.int32)
        instance[on_face] = faces["obj"].take(face_of)
        instance[on_ground] = GROUND_ID
        with np.errstate(divide="ignore"):
            depth = np.where(zbuf > 0, 1.0 / zbuf, np.float32(np.inf))
        return Rendering(image=image, instance=instance.reshape(self.height, self.width), depth=depth)

    def _pixel_uv(self, pix: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """float32 column u and row v of flat pixel indices."""
        return self._flat_u.take(pix), self._flat_v.take(pix)

    def _shade_ground(self, world: World, rot: np.ndarray, origin: np.ndarray, pix: np.ndarray,
                      depth: np.ndarray) -> np.ndarray:
        u, v = self._pixel_uv(pix)
        M = (rot @ self.K_inv).astype(np.float32)  # pixel (u, v, 1) -> map direction with unit depth
        x = np.float32(origin[0]) + depth * (M[0, 0] * u + M[0, 1] * v + M[0, 2])
        y = np.float32(origin[1]) + depth * (M[1, 0] * u + M[1, 1] * v + M[1, 2])
        kind = world.roads.surface(x, y)
        return shade_ground(kind, x, y, depth)

    def _rasterise(self, world: World, t: float, rot: np.ndarray, origin: np.ndarray, zbuf: np.ndarray,
                   fbuf: np.ndarray) -> dict[str, np.ndarray]:
        """Draw every visible box face into the z-buffer; returns the per-face table of the drawn faces."""
        boxes = world.boxes_at(t, include_ego=False)
        reach = self.render_distance + np.linalg.norm(boxes.size, axis=1) / 2
        boxes = boxes.select(np.linalg.norm(boxes.centre[:, :2] - origin[:2], axis=1) < reach)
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
        lo = np.maximum(lo, 0)
        hi = np.minimum(hi, [self.width, self.height])
        area = np.prod(np.clip(hi - lo, 0, None), axis=1)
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
        inverse-depth planes (F, 3), face ids (F,). Pixel centres inside all four edges are covered."""
        size = np.clip(hi - lo, 0, None)
        counts = size[:, 0] * size[:, 1]
        if counts.sum() == 0:
            return
        # Edge functions a u + b v + c of the four edges in bounding-box coordinates (small numbers keep float32
        # exact enough), with the inverse-depth plane and the box origin: one (17, F) table, repeated to one column per pixel.
        local = (uv - lo[:, None, :]).astype(np.float32)
        edge = np.roll(local, -1, axis=1) - local
        table = np.concatenate([-edge[..., 1], edge[..., 0], edge[..., 1] * local[..., 0]
                                - edge[..., 0] * local[..., 1], planes.astype(np.float32),
                                lo.astype(np.float32)], axis=1).T
        per_pixel = np.repeat(table, counts, axis=1)
        width = np.repeat(size[:, 0].astype(np.int32), counts)
        k = np.arange(len(width), dtype=np.int32) - np.repeat((np.cumsum(counts) - counts).astype(np.int32), counts)
        row = k // width
        col = (k - row * width).astype(np.float32)
        row = row.astype(np.float32)
        cross = [per_pixel[e] * col + per_pixel[4 + e] * row + per_pixel[8 + e] for e in range(4)]
        low = np.minimum(np.minimum(cross[0], cross[1]), np.minimum(cross[2], cross[3]))
        high = np.maximum(np.maximum(cross[0], cross[1]), np.maximum(cross[2], cross[3]))
        inside = np.flatnonzero((low >= 0) | (high <= 0))
        u = per_pixel[15].take(inside) + col.take(inside)
        v = per_pixel[16].take(inside) + row.take(inside)
        inv = per_pixel[12].take(inside) * u + per_pixel[13].take(inside) * v + per_pixel[14].take(inside)
        pix = v.astype(np.int64) * self.width + u.astype(np.int64)
        zflat = zbuf.reshape(-1)
        np.maximum.at(zflat, pix, inv)
        win = np.flatnonzero(inv == zflat.take(pix))
        face = np.repeat(ids.astype(np.int32), counts).take(inside.take(win))
        fbuf.reshape(-1)[pix.take(win)] = face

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
        s_plane, t_plane = (e1 @ self.K_inv).astype(np.float32), (e2 @ self.K_inv).astype(np.float32)
        f32 = np.float32
        # One contiguous array per quantity: per-pixel gathers from small tables stay in cache.
        return {"inv_depth": inv_depth, "obj": obj.astype(np.int32), "is_top": face_i >= 4,
                "material": world.material[obj].astype(np.int32), "colour": np.ascontiguousarray(world.colour[obj].T, dtype=f32),
                "s0": s_plane[:, 0].copy(), "s1": s_plane[:, 1].copy(), "s2": s_plane[:, 2].copy(),
                "s_offset": (np.einsum("ij,ij->i", e1, tex_origin) - (obj % 97) * 3.7).astype(f32),
                "t0": t_plane[:, 0].copy(), "t1": t_plane[:, 1].copy(), "t2": t_plane[:, 2].copy(),
                "t_offset": np.einsum("ij,ij->i", e2, tex_origin).astype(f32),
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
        if self._step == 1:
            return inv
        return cv2.resize(inv, (self.width, self.height), interpolation=cv2.INTER_LINEAR)

    def _shade_faces(self, world: World, faces: dict[str, np.ndarray], f: np.ndarray, pix: np.ndarray,
                     depth: np.ndarray) -> np.ndarray:
        u, v = self._pixel_uv(pix)
        s = depth * (faces["s0"].take(f) * u + faces["s1"].take(f) * v + faces["s2"].take(f))
        s -= faces["s_offset"].take(f)
        t = depth * (faces["t0"].take(f) * u + faces["t1"].take(f) * v + faces["t2"].take(f))
        t -= faces["t_offset"].take(f)
        return shade_faces(faces["material"].take(f), faces["colour"].take(f, axis=1), faces["light"].take(f), s, t,
                           faces["height"].take(f), faces["is_top"].take(f), depth)
