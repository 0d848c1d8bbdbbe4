"""Benchmark: generate a 20 s scene (400 sweeps, six 800x450 cameras at 12 Hz = 1440 images) and compare with the
60 s budget and with a naive per-ray / per-pixel Python loop measured on a sample in the same run, scaled up.

    python bench/bench_simulate.py [--duration 20] [--workers 2] [--resolution 800x450] [--cameras 6] [--jpeg]

``--jpeg`` also JPEG-encodes every image (what the bag writer does), counted in the time; ``--cameras N`` keeps the
first N cameras (N = 1 gives 240 images in 20 s). After the timed run it also prints the single-process time of
one image, one JPEG encoding and one sweep, sampled over the scene.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time

import cv2
import numpy as np

from selfsup_motion_ros.core.types import CameraFrame, Sweep
from selfsup_motion_ros.sim.boxes import box_rotations
from selfsup_motion_ros.sim.config import SimConfig, parse_resolution
from selfsup_motion_ros.sim.layout import generate_world
from selfsup_motion_ros.sim.rig import Rig
from selfsup_motion_ros.sim.scene import simulate_scene
from selfsup_motion_ros.sim.world import Boxes, World

BUDGET_S = 60.0


def _naive_ray(origin: tuple[float, float, float], d: tuple[float, float, float], boxes: list[tuple]) -> float:
    """Nearest box hit of one ray by a Python loop over every box (scalar slab test)."""
    best = math.inf
    for cx, cy, cz, c, s, hx, hy, hz in boxes:
        rx, ry, rz = origin[0] - cx, origin[1] - cy, origin[2] - cz
        o = (c * rx + s * ry, -s * rx + c * ry, rz)
        v = (c * d[0] + s * d[1], -s * d[0] + c * d[1], d[2])
        t0, t1 = -math.inf, math.inf
        for k, h in enumerate((hx, hy, hz)):
            if abs(v[k]) < 1e-12:
                if abs(o[k]) > h:
                    t0 = math.inf
                    break
                continue
            a, b = (-h - o[k]) / v[k], (h - o[k]) / v[k]
            t0, t1 = max(t0, min(a, b)), min(t1, max(a, b))
        if t0 <= t1 and 0 < t0 < best:
            best = t0
    return best


def _box_rows(boxes: Boxes) -> list[tuple]:
    rot = box_rotations(boxes.yaw)
    return [(*boxes.centre[i], rot[i, 0, 0], rot[i, 1, 0], *(boxes.size[i] / 2)) for i in range(len(boxes))]


def naive_seconds(world: World, rig: Rig, *, sweeps: int, images: int, sample: int = 300) -> tuple[float, float]:
    """Estimated time [s] of a per-ray Python loop for all sweeps and of a per-pixel loop for all images."""
    t = world.duration_s / 2
    rows = _box_rows(world.boxes_at(t, include_ego=True))
    rng = np.random.default_rng(0)
    T = world.ego_pose(t) @ rig.T_base_lidar
    dirs = rig.lidar.dirs[rng.choice(rig.lidar.ray_count, sample, replace=False)] @ T[:3, :3].T
    origin = tuple(T[:3, 3])
    start = time.perf_counter()
    for d in dirs:
        _naive_ray(origin, tuple(d), rows)
    per_ray = (time.perf_counter() - start) / sample
    cam = next(iter(rig.cameras.values()))
    Tc = world.ego_pose(t) @ cam.T_base_cam
    pix = rng.uniform([0, 0], [cam.width, cam.height], size=(sample, 2))
    rays = np.column_stack([pix, np.ones(sample)]) @ cam.K_inv.T @ Tc[:3, :3].T
    start = time.perf_counter()
    for d in rays:
        _naive_ray(tuple(Tc[:3, 3]), tuple(d / np.linalg.norm(d)), rows)
    per_pixel = (time.perf_counter() - start) / sample
    return per_ray * rig.lidar.ray_count * sweeps, per_pixel * cam.width * cam.height * images


def stage_milliseconds(world: World, rig: Rig, *, jpeg_quality: int, samples: int = 4) -> dict[str, float]:
    """Mean single-process time [ms] of one camera image (every camera at ``samples`` times), of its JPEG encoding
    and of one LiDAR sweep (at the same times)."""
    times = (np.arange(samples) + 0.5) * world.duration_s / samples
    out = {"image": 0.0, "jpeg": 0.0, "sweep": 0.0}
    for t in times:
        for cam in rig.cameras.values():
            start = time.perf_counter()
            image = cam.render(world, float(t), buffers=False).image
            out["image"] += time.perf_counter() - start
            start = time.perf_counter()
            cv2.imencode(".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
            out["jpeg"] += time.perf_counter() - start
        start = time.perf_counter()
        rig.lidar.cast(world, float(t), np.random.default_rng(0))
        out["sweep"] += time.perf_counter() - start
    images = samples * len(rig.cameras)
    return {"image": 1e3 * out["image"] / images, "jpeg": 1e3 * out["jpeg"] / images,
            "sweep": 1e3 * out["sweep"] / samples}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--resolution", default="800x450")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--cameras", type=int, default=6, help="use the first N cameras of the rig (default 6)")
    parser.add_argument("--jpeg", action="store_true", help="JPEG-encode every image as part of the timed work")
    args = parser.parse_args()
    rig_cameras = SimConfig().cameras
    if not 1 <= args.cameras <= len(rig_cameras):
        parser.error(f"--cameras must be in [1, {len(rig_cameras)}], got {args.cameras}")
    config = dataclasses.replace(SimConfig(), resolution=parse_resolution(args.resolution),
                                 cameras=rig_cameras[:args.cameras])

    start = time.perf_counter()
    world = generate_world(config, seed=args.seed, duration_s=args.duration)
    t_world = time.perf_counter() - start
    sweeps = images = points = 0
    start = time.perf_counter()
    for event in simulate_scene(config, seed=args.seed, duration_s=args.duration, workers=args.workers):
        if isinstance(event.data, Sweep):
            sweeps += 1
            points += len(event.data.points)
        elif isinstance(event.data, CameraFrame):
            images += 1
            if args.jpeg:
                cv2.imencode(".jpg", cv2.cvtColor(event.data.image, cv2.COLOR_RGB2BGR),
                             [cv2.IMWRITE_JPEG_QUALITY, config.jpeg_quality])
    elapsed = time.perf_counter() - start

    rig = Rig(config)
    naive_lidar, naive_camera = naive_seconds(world, rig, sweeps=sweeps, images=images)
    stages = stage_milliseconds(world, rig, jpeg_quality=config.jpeg_quality)
    print(f"scene: {args.duration:.0f} s, seed {args.seed}, {sweeps} sweeps ({points / max(sweeps, 1):.0f} points "
          f"each), {images} images {args.resolution} from {args.cameras} cameras, workers {args.workers}, "
          f"jpeg {'on' if args.jpeg else 'off'}")
    print(f"world generation alone: {t_world:.2f} s (included in the total)")
    print(f"total generation time:  {elapsed:.1f} s  -> {elapsed / BUDGET_S:.2f} x the {BUDGET_S:.0f} s budget "
          f"({'within' if elapsed <= BUDGET_S else 'OVER'} budget)")
    print(f"per stage, one process (after the run): image {stages['image']:.1f} ms, JPEG {stages['jpeg']:.1f} ms, "
          f"sweep {stages['sweep']:.1f} ms")
    naive = naive_lidar + naive_camera
    print(f"naive Python loop (per ray / per pixel over all boxes, sampled and scaled): {naive:.0f} s "
          f"(LiDAR {naive_lidar:.0f} s, cameras {naive_camera:.0f} s) -> vectorised is {naive / elapsed:.0f}x faster")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
