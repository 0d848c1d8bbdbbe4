"""Per-stage time of labelling one window's new sweep with six 800x450 cameras (DIS; ``--resolution 1920x1080`` for
a real rig's), against the 0.5 s budget and two naive baselines measured in the same run: a per-point Python loop for
the lift, and DIS MEDIUM at full resolution. Also the JPEG decoding of one image at that size, in full and at half
size (``cv2.IMREAD_REDUCED_COLOR_2``), which the labeler pays for every camera frame a window pairs (frames are
decoded on first use, ``core.types.CameraFrame``).

In steady state a window needs one newly labelled sweep (its t + 1.0 s frame; the others are cached from earlier
windows), so "one window" here is one sweep labelled with six camera pairs.

``--quality`` instead labels sweeps of simulated scenes (selfsup_motion_ros.sim, six cameras at 12 Hz) and scores
them against the simulator's exact per-point instances: moving-point recall, static precision, piece purity and
pieces per moving object (targets 0.8, 0.97, 0.9). ``--pictures DIR`` saves pictures of the first labelled sweep.

    python bench/bench_labels.py [--repeats 3] [--threads 2] [--resolution 1920x1080] [--set flow.scale=0.25]
    python bench/bench_labels.py --quality --seeds 11 12 --sweeps 6 [--pictures DIR]
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np

from selfsup_motion_ros.core.bev import GridConfig
from selfsup_motion_ros.core.geometry import invert_se3, se3, yaw_to_rotation
from selfsup_motion_ros.core.types import CameraCalibration
from selfsup_motion_ros.labels.config import LabelsConfig
from selfsup_motion_ros.labels.ego_flow import CameraPair
from selfsup_motion_ros.labels.flow import DisFlow
from selfsup_motion_ros.labels.pipeline import STAGES, SweepLabeler

FOCAL_PER_WIDTH = 633.0 / 800  # nuScenes' front camera: 633 px focal length at 800 px width
YAWS = (0.0, 0.96, -0.96, np.pi, 1.92, -1.92)  # nuScenes-like six-camera ring [rad]
R_BODY_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
BUDGET_S = 0.5


def texture(seed: int, width: int, height: int) -> np.ndarray:
    """(height + 40, width + 40) uint8 smooth random texture."""
    rng = np.random.default_rng(seed)
    noise = rng.uniform(0, 255, (height // 4 + 10, width // 4 + 10)).astype(np.float32)
    big = cv2.resize(noise, (width + 40, height + 40), interpolation=cv2.INTER_CUBIC)
    return np.clip(big, 0, 255).astype(np.uint8)


def camera_pairs(speed: float = 8.0, dt: float = 1 / 12, *, width: int = 800, height: int = 450
                 ) -> list[CameraPair]:
    """Six camera pairs whose second image is the first shifted by a few pixels (ego-like motion)."""
    pairs = []
    focal = FOCAL_PER_WIDTH * width
    K = np.array([[focal, 0, width / 2], [0, focal, height / 2], [0, 0, 1.0]])
    for i, yaw in enumerate(YAWS):
        base = texture(i, width, height)
        shift = (int(round(3 * np.sin(yaw))) + 2) * max(1, width // 800)
        img0 = np.repeat(base[20:20 + height, 20:20 + width, None], 3, 2)
        img1 = np.repeat(base[20:20 + height, 20 + shift:20 + shift + width, None], 3, 2)
        T_base_cam = se3(yaw_to_rotation(yaw) @ R_BODY_OPTICAL, np.array([1.0, 0.0, 1.6]))
        T0 = invert_se3(T_base_cam)
        T1 = invert_se3(se3(translation=[speed * dt, 0, 0]) @ T_base_cam)
        calib = CameraCalibration(camera=f"cam{i}", frame_id=f"cam{i}", width=width, height=height, K=K)
        pairs.append(CameraPair(calibration=calib, image0=img0, image1=img1, stamp0_ns=0,
                                stamp1_ns=int(dt * 1e9), T_cam0_ref=T0, T_cam1_ref=T1))
    return pairs


def decode_times_ms(image: np.ndarray, *, repeats: int = 10) -> tuple[float, float]:
    """Median time [ms] to decode ``image`` as a quality-90 JPEG in full and at half size."""
    data = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 90])[1]
    out = []
    for flag in (cv2.IMREAD_COLOR, cv2.IMREAD_REDUCED_COLOR_2):
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            cv2.imdecode(data, flag)
            times.append(time.perf_counter() - start)
        out.append(float(np.median(times)) * 1e3)
    return out[0], out[1]


def sweep(n_beams: int = 32, n_azimuth: int = 1085, seed: int = 0) -> np.ndarray:
    """(~34k, 4) float32 points: a ground disc and walls/objects at random ranges, like one nuScenes sweep."""
    rng = np.random.default_rng(seed)
    az = np.linspace(-np.pi, np.pi, n_azimuth, endpoint=False)
    el = np.deg2rad(np.linspace(-30.67, 10.67, n_beams))
    az, el = np.meshgrid(az, el)
    wall = rng.uniform(6, 40, n_azimuth)[None, :].repeat(n_beams, 0)
    ground = np.where(el < -0.01, 1.84 / np.tan(-el), np.inf)
    rng_h = np.minimum(ground, wall)
    x, y = rng_h * np.cos(az), rng_h * np.sin(az)
    z = 1.84 + rng_h * np.tan(el)
    keep = rng_h < 70
    pts = np.stack([x[keep], y[keep], z[keep], rng.uniform(0, 100, keep.sum())], 1)
    return pts.astype(np.float32)


def lift_loop(points: np.ndarray, P: np.ndarray, uv_end: np.ndarray) -> np.ndarray:
    """Naive baseline: T_new built and solved point by point."""
    out = np.zeros((len(points), 3))
    for i, (x, y, z) in enumerate(points[:, :3]):
        T_new = np.c_[P[:, 0], P[:, 1], P[:, 2] * z + P[:, 3]]
        q = np.linalg.solve(T_new, np.r_[uv_end[i], 1.0])
        out[i, :2] = q[:2] / q[2] - (x, y)
    return out


def sim_pairs(world, cameras, calibrations, t: float, rate_hz: float) -> list[CameraPair]:
    """Each simulated camera's frame nearest the sweep at t [s] and the next one; points frame = base_link at t."""
    T_map_base = world.ego_pose(t)
    pairs = []
    for cam, calib in zip(cameras, calibrations):
        k = round((t - cam.config.phase) * rate_hz)
        t0 = cam.config.phase + k / rate_hz
        t1 = t0 + 1 / rate_hz
        images, transforms = [], []
        for ti in (t0, t1):
            images.append(cam.render(world, ti).image)
            transforms.append(invert_se3(world.ego_pose(ti) @ cam.T_base_cam) @ T_map_base)
        pairs.append(CameraPair(calibration=calib, image0=images[0], image1=images[1], stamp0_ns=int(t0 * 1e9),
                                stamp1_ns=int(t1 * 1e9), T_cam0_ref=transforms[0], T_cam1_ref=transforms[1]))
    return pairs


def parse_overrides(items: list[str]) -> LabelsConfig:
    """LabelsConfig with ``section.key=value`` overrides (YAML values), e.g. ``flow.dis_preset=medium``."""
    from selfsup_motion_ros.commands.options import set_overrides
    from selfsup_motion_ros.config import load_config

    return load_config(overrides={"labels": set_overrides(items)}).labels


def quality_on_sim(seeds: list[int], sweeps: int, *, config: LabelsConfig, duration: float, moving_speed: float,
                   pictures: str | None) -> None:
    """Label ``sweeps`` sweeps per simulated scene and print the quality against exact per-point instances."""
    from selfsup_motion_ros.labels.pictures import save_pictures
    from selfsup_motion_ros.labels.quality import LabelQuality
    from selfsup_motion_ros.core.geometry import transform_points
    from selfsup_motion_ros.sim.camera import Camera, calibration
    from selfsup_motion_ros.sim.config import SimConfig
    from selfsup_motion_ros.sim.layout import generate_world
    from selfsup_motion_ros.sim.lidar import Lidar
    from selfsup_motion_ros.sim.world import EGO_INDEX

    sim = SimConfig()
    grid = GridConfig()
    labeler = SweepLabeler(config, grid)
    total = LabelQuality()
    for seed in seeds:
        world = generate_world(sim, seed=seed, duration_s=duration)
        lidar = Lidar(sim.lidar, sim.lidar.mount.T_base_body())
        cameras = [Camera(c, sim.resolution, render_distance=sim.render_distance) for c in sim.cameras]
        calibrations = [calibration(c, sim.resolution) for c in sim.cameras]
        per_seed = LabelQuality()
        rng = np.random.default_rng(seed)
        for t in np.round(np.linspace(1.0, duration - 1.5, sweeps) * 20) / 20:
            returns = lidar.cast(world, float(t), rng)
            keep = returns.instance != EGO_INDEX
            points = transform_points(lidar.T_base_lidar, returns.points[keep])
            instance = returns.instance[keep]
            labels = labeler.label(points, sim_pairs(world, cameras, calibrations, float(t), sim.camera_rate_hz),
                                   lidar_origin=lidar.T_base_lidar[:3, 3], keep_debug=pictures is not None)
            boxes = world.boxes_at(float(t), include_ego=False)
            speed_of = np.zeros(len(world.instance_id))
            speed_of[boxes.index] = np.linalg.norm(boxes.velocity[:, :2], axis=1)
            speed = np.where(instance >= 0, speed_of[np.maximum(instance, 0)], 0.0)
            crop = grid.in_crop(points)
            for q in (per_seed, total):
                q.add(labels.mask[crop], labels.pieces[crop], instance[crop], speed[crop] > moving_speed,
                      speed[crop], fast_speed=2.0)
            if pictures is not None:
                save_pictures(pictures, f"sim{seed}_t{t:.2f}", points, labels, grid=grid)
                pictures = None
        print(f"seed {seed}: " + ", ".join(f"{k} {v:.3f}" for k, v in per_seed.summary().items()))
    print("all: " + ", ".join(f"{k} {v:.3f}" for k, v in total.summary().items()))
    per_sweep = {k: v / max(total.sweeps, 1) * 1000 for k, v in labeler.timer.seconds.items()}
    print("labelling per sim sweep [ms]: " + ", ".join(f"{k} {v:.0f}" for k, v in per_sweep.items())
          + f", total {sum(per_sweep.values()):.0f}")
    summary = total.summary()
    for key, target in (("moving_recall", 0.8), ("static_precision", 0.97), ("piece_purity", 0.9)):
        print(f"  {key:<17s} {summary[key]:.3f}  target {target}  ratio {summary[key] / target:.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--resolution", default="800x450", help="camera WIDTHxHEIGHT of the timing run")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--quality", action="store_true", help="label simulated scenes and score the labels")
    parser.add_argument("--seeds", type=int, nargs="+", default=[11, 12])
    parser.add_argument("--sweeps", type=int, default=6, help="--quality: sweeps per scene")
    parser.add_argument("--duration", type=float, default=12.0, help="--quality: scene length [s]")
    parser.add_argument("--moving-speed", type=float, default=1.0, help="--quality: moving above this [m/s]")
    parser.add_argument("--pictures", help="--quality: save pictures of the first sweep here")
    parser.add_argument("--set", nargs="*", default=[], metavar="SECTION.KEY=VALUE",
                        help="labels config overrides, e.g. flow.dis_preset=medium mask.min_tau_2d=2")
    args = parser.parse_args()
    cv2.setNumThreads(args.threads)
    import torch
    torch.set_num_threads(1)
    if args.quality:
        quality_on_sim(args.seeds, args.sweeps, config=parse_overrides(args.set), duration=args.duration,
                       moving_speed=args.moving_speed, pictures=args.pictures)
        return

    from selfsup_motion_ros.sim.config import parse_resolution

    width, height = parse_resolution(args.resolution)
    points, pairs = sweep(), camera_pairs(width=width, height=height)
    config = parse_overrides(args.set)
    labeler = SweepLabeler(config, GridConfig())  # the flow backend the config names
    labeler.label(points, pairs, lidar_origin=np.array([0.94, 0, 1.84]))  # warm-up
    labeler.timer.seconds.clear()
    start = time.perf_counter()
    for _ in range(args.repeats):
        labels = labeler.label(points, pairs, lidar_origin=np.array([0.94, 0, 1.84]))
    total = (time.perf_counter() - start) / args.repeats
    print(f"one window = one sweep of {len(points)} points, {len(pairs)} cameras {width}x{height}, "
          f"DIS {config.flow.dis_preset} at scale {config.flow.scale} (max width {config.flow.max_width or '-'} px), "
          f"SLIC at scale {config.pieces.scale} (max width {config.pieces.max_width or '-'} px), "
          f"{args.threads} OpenCV threads; mean of {args.repeats}")
    for stage in STAGES:
        print(f"  {stage:<13s} {labeler.timer.seconds[stage] / args.repeats * 1000:8.1f} ms")
    print(f"  {'total':<13s} {total * 1000:8.1f} ms   seen {labels.seen.mean():.2f}, "
          f"pieces {labels.pieces.max() + 1}")
    print(f"budget {BUDGET_S:.2f} s: total / budget = {total / BUDGET_S:.2f}")
    full_ms, half_ms = decode_times_ms(pairs[0].image0)
    print(f"JPEG decoding of one {width}x{height} image: full {full_ms:.1f} ms, half size {half_ms:.1f} ms "
          f"(x{full_ms / half_ms:.1f}); per second of six cameras at 12 Hz: {72 * full_ms / 1000:.2f} s of CPU in full")

    # Baseline 1: DIS MEDIUM at full resolution for the flow stage.
    medium = DisFlow(preset="medium", scale=1.0)
    start = time.perf_counter()
    for pair in pairs:
        medium(pair.image0, pair.image1)
    medium_s = time.perf_counter() - start
    flow_s = labeler.timer.seconds["flow"] / args.repeats
    print(f"flow: DIS MEDIUM full-res {medium_s * 1000:.1f} ms vs ours {flow_s * 1000:.1f} ms: "
          f"speed-up {medium_s / flow_s:.1f}x")

    # Baseline 2: the lift point by point (measured on 2000 points, scaled to the visible points of one camera).
    from selfsup_motion_ros.labels.ego_flow import ego_flow
    from selfsup_motion_ros.labels.lift import lift_flow
    proj = ego_flow(points, pairs[0])
    vis_pts = points[proj.visible]
    uv_end = proj.uv0[proj.visible] + 0.5
    subset = min(2000, len(vis_pts))
    start = time.perf_counter()
    lift_loop(vis_pts[:subset], pairs[0].projection0, uv_end[:subset])
    loop_s = (time.perf_counter() - start) * len(vis_pts) / subset
    start = time.perf_counter()
    for _ in range(10):
        lift_flow(vis_pts, pairs[0].projection0, uv_end)
    vec_s = (time.perf_counter() - start) / 10
    print(f"lift of {len(vis_pts)} points (one camera): per-point loop {loop_s * 1000:.1f} ms vs vectorised "
          f"{vec_s * 1000:.2f} ms: speed-up {loop_s / vec_s:.0f}x")


if __name__ == "__main__":
    main()
