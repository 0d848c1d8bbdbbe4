"""Labels on a small ray-cast scene: ground plane, a static wall and a moving box, textured so optical flow works.

The renderer here is deliberately tiny (axis-aligned boxes + ground plane, procedural texture fixed to each
object's surface) so the tests are independent of the simulator.
"""

from __future__ import annotations

import dataclasses

from dataclasses import dataclass

import numpy as np
import pytest

from selfsup_motion_ros.core.bev import GridConfig
from selfsup_motion_ros.core.geometry import invert_se3, se3, yaw_to_rotation
from selfsup_motion_ros.core.pose_buffer import PoseBuffer
from selfsup_motion_ros.core.reduction import reduced_calibration
from selfsup_motion_ros.core.types import CameraCalibration, CameraFrame, Sweep
from selfsup_motion_ros.labels.builder import WindowBuilder
from selfsup_motion_ros.labels.config import FlowConfig, LabelsConfig, MaskConfig, WindowConfig
from selfsup_motion_ros.labels.ego_flow import CameraPair
from selfsup_motion_ros.labels.flow import DisFlow
from selfsup_motion_ros.labels.mask import DYNAMIC, IGNORE, STATIC
from selfsup_motion_ros.labels.pieces import NO_PIECE
from selfsup_motion_ros.labels.pipeline import SweepLabeler
from selfsup_motion_ros.labels.quality import LabelQuality
from selfsup_motion_ros.training.samples import TrainingSample

WIDTH, HEIGHT, FOCAL = 320, 180, 160.0
K = np.array([[FOCAL, 0, (WIDTH - 1) / 2], [0, FOCAL, (HEIGHT - 1) / 2], [0, 0, 1.0]])
# Optical frame (z forward, x right, y down) in a body frame looking along body +x with z up.
R_BODY_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
NS = 1_000_000_000


@dataclass
class Box:
    """Axis-aligned box: centre at time 0 [m], size [m], velocity [m/s], id; texture moves with it."""

    centre: np.ndarray
    size: np.ndarray
    velocity: np.ndarray
    ident: int

    def centre_at(self, t: float) -> np.ndarray:
        return self.centre + self.velocity * t


def scene() -> list[Box]:
    """A long static wall 9 m to the ego's left and a car-sized box (0.25 m clearance) moving at 6 m/s in front of it."""
    return [
        Box(np.array([10.0, 9.0, 1.5]), np.array([60.0, 0.6, 3.0]), np.zeros(3), 1),
        Box(np.array([6.0, 4.5, 1.05]), np.array([4.0, 1.8, 1.6]), np.array([6.0, 0.0, 0.0]), 2),
    ]


def texture(p: np.ndarray) -> np.ndarray:
    """Smooth grey texture of surface coordinates (N, 3) [m] -> (N,) in [0, 255]."""
    return (128 + 50 * np.sin(2.1 * p[:, 0] + 0.7 * p[:, 2]) * np.cos(1.7 * p[:, 1] - 1.3 * p[:, 2])
            + 35 * np.sin(5.3 * p[:, 0] + 4.1 * p[:, 1] + 3.7 * p[:, 2]) + 20 * np.cos(9.1 * p[:, 0] - 7.7 * p[:, 1]))


def cast(origins: np.ndarray, dirs: np.ndarray, boxes: list[Box], t: float) -> tuple[np.ndarray, np.ndarray,
                                                                                        np.ndarray]:
    """Ray cast (N, 3) rays: hit distance (inf = none), object id (0 ground, -1 none) and surface coordinates."""
    n = len(dirs)
    dist = np.full(n, np.inf)
    ident = np.full(n, -1)
    local = np.zeros((n, 3))
    with np.errstate(divide="ignore", invalid="ignore"):
        t_ground = np.where(dirs[:, 2] < -1e-9, -origins[:, 2] / dirs[:, 2], np.inf)
    hit = t_ground < dist
    dist[hit], ident[hit] = t_ground[hit], 0
    local[hit] = origins[hit] + dirs[hit] * t_ground[hit, None]
    for box in boxes:
        c = box.centre_at(t)
        lo, hi = c - box.size / 2, c + box.size / 2
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (lo - origins) / dirs, (hi - origins) / dirs
        t_near = np.nanmax(np.minimum(t1, t2), axis=1)
        t_far = np.nanmin(np.maximum(t1, t2), axis=1)
        hit = (t_near <= t_far) & (t_near > 0) & (t_near < dist)
        dist[hit], ident[hit] = t_near[hit], box.ident
        local[hit] = origins[hit] + dirs[hit] * t_near[hit, None] - c + 100.0 * box.ident
    return dist, ident, local


def ego_pose(t: float, speed: float) -> np.ndarray:
    """T_map_base at time t [s]: driving along +x at ``speed`` [m/s]."""
    return se3(translation=np.array([speed * t, 0.0, 0.0]))


def camera_T_base(yaw: float) -> np.ndarray:
    """T_base_cam of a camera 1.6 m up at the base origin, yawed by ``yaw`` [rad]."""
    return se3(yaw_to_rotation(yaw) @ R_BODY_OPTICAL, np.array([0.0, 0.0, 1.6]))


def render(T_map_cam: np.ndarray, boxes: list[Box], t: float) -> np.ndarray:
    """(H, W, 3) uint8 image of the scene at time t from a camera at T_map_cam."""
    u, v = np.meshgrid(np.arange(WIDTH), np.arange(HEIGHT))
    rays = np.stack([(u - K[0, 2]) / FOCAL, (v - K[1, 2]) / FOCAL, np.ones_like(u, dtype=float)], -1).reshape(-1, 3)
    dirs = rays @ T_map_cam[:3, :3].T
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    origins = np.broadcast_to(T_map_cam[:3, 3], dirs.shape)
    dist, ident, local = cast(origins, dirs, boxes, t)
    grey = np.where(ident >= 0, texture(local), 200.0).reshape(HEIGHT, WIDTH)
    return np.repeat(np.clip(grey, 0, 255).astype(np.uint8)[..., None], 3, axis=2)


def lidar(T_map_base: np.ndarray, boxes: list[Box], t: float) -> tuple[np.ndarray, np.ndarray]:
    """(N, 4) float32 points in base_link from a LiDAR 1.8 m up, and each point's object id."""
    az, el = np.meshgrid(np.linspace(-np.pi, np.pi, 720, endpoint=False), np.deg2rad(np.linspace(-25, 8, 24)))
    dirs_base = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1).reshape(-1, 3)
    origin_base = np.array([0.0, 0.0, 1.8])
    dirs = dirs_base @ T_map_base[:3, :3].T
    origins = np.broadcast_to(T_map_base[:3, :3] @ origin_base + T_map_base[:3, 3], dirs.shape)
    dist, ident, _ = cast(origins, dirs, boxes, t)
    ok = dist < 40
    pts = origin_base + dirs_base[ok] * dist[ok, None]
    return np.concatenate([pts, np.ones((len(pts), 1))], 1).astype(np.float32), ident[ok]


def calibration(name: str) -> CameraCalibration:
    return CameraCalibration(camera=name, frame_id=name, width=WIDTH, height=HEIGHT, K=K)


def pair_for(t: float, dt: float, speed: float, yaw: float, boxes: list[Box]) -> CameraPair:
    """Camera pair (images at t and t + dt) for a sweep at t, points in base_link at t."""
    T_base_cam = camera_T_base(yaw)
    images, T_cam_ref = [], []
    for tt in (t, t + dt):
        T_map_cam = ego_pose(tt, speed) @ T_base_cam
        images.append(render(T_map_cam, boxes, tt))
        T_cam_ref.append(invert_se3(T_map_cam) @ ego_pose(t, speed))
    return CameraPair(calibration=calibration(f"cam_{yaw:.2f}"), image0=images[0], image1=images[1],
                      stamp0_ns=int(t * NS), stamp1_ns=int((t + dt) * NS), T_cam0_ref=T_cam_ref[0],
                      T_cam1_ref=T_cam_ref[1])


def _label_scene(config: LabelsConfig):
    boxes = scene()
    speed, t, dt = 3.0, 0.0, 1 / 12
    points, ident = lidar(ego_pose(t, speed), boxes, t)
    pairs = [pair_for(t, dt, speed, yaw, boxes) for yaw in (np.pi / 4, np.pi / 2)]
    labeler = SweepLabeler(config, GridConfig(), flow=DisFlow(preset="medium", scale=1.0))
    labels = labeler.label(points, pairs, lidar_origin=np.array([0.0, 0.0, 1.8]), keep_debug=True)
    return points, ident, labels


@pytest.fixture(scope="module")
def labelled():
    return _label_scene(LabelsConfig())


def test_moving_box_dynamic_and_wall_static(labelled):
    points, ident, labels = labelled
    seen = labels.seen
    box = (ident == 2) & seen & ~labels.ground  # the box's lowest rim is within the ground band, hence static
    wall = (ident == 1) & seen
    assert box.sum() > 50 and wall.sum() > 200
    assert np.mean(labels.mask[box] == DYNAMIC) > 0.8
    assert np.mean(labels.mask[wall] == STATIC) > 0.9


def test_ground_static_and_unseen_ignored_unless_their_object_voted(labelled):
    points, ident, labels = labelled
    assert np.all(labels.mask[labels.ground] == STATIC)
    ground = ident == 0
    assert np.mean(labels.ground[ground]) > 0.95
    assert np.mean(labels.ground[ident == 2]) < 0.1
    # a point no camera sees takes the state of its object's seen points (labels.mask.object_vote), else none
    unseen = ~labels.seen & ~labels.ground
    voted = unseen & (labels.mask != IGNORE)
    assert voted.sum() > 20 and (unseen & ~voted).sum() > 0
    assert np.all(labels.mask[voted & (ident == 1)] == STATIC)  # the wall beyond the cameras' view
    assert np.all(labels.mask[voted & (ident == 2)] == DYNAMIC)  # the moving box's hidden side
    # ground that the ground estimate took for an object's base joins that object's cluster and state
    base = voted & (ident == 0)

    def gap(to):
        return np.linalg.norm(points[base, None, :2] - points[None, ident == to, :2], axis=2).min(axis=1)

    near_box, near_wall = gap(2) < 0.5, gap(1) < 0.5
    assert base.sum() > 0 and np.all(near_box ^ near_wall)
    assert np.all(labels.mask[base] == np.where(near_box, DYNAMIC, STATIC))
    assert np.all(np.isin(ident[voted], [0, 1, 2]))


def test_unseen_ignored_point_by_point_without_the_vote():
    points, ident, labels = _label_scene(LabelsConfig(mask=MaskConfig(object_vote=0.0)))
    assert np.all(labels.mask[~labels.seen & ~labels.ground] == IGNORE)


def test_pieces_never_straddle_objects(labelled):
    points, ident, labels = labelled
    ids = np.unique(labels.pieces[labels.pieces != NO_PIECE])
    assert len(ids) >= 1
    for piece in ids:
        owners = np.unique(ident[labels.pieces == piece])
        assert len(owners) == 1, f"piece {piece} covers objects {owners}"
    # the moving box carries pieces
    assert np.mean(labels.pieces[(ident == 2) & labels.seen] != NO_PIECE) > 0.5


def _stream(duration: float, *, speed: float, cameras: dict[str, float], drop_info: str | None = None,
            bad_size: str | None = None, bad_rows: int = 2):
    """Sweeps at 20 Hz, images at 12 Hz, ego poses and extrinsics, in arrival order."""
    boxes = scene()
    poses = PoseBuffer()
    poses.add_static("base_link", "lidar", se3())
    for name, yaw in cameras.items():
        poses.add_static("base_link", name, camera_T_base(yaw))
    events = []
    for k in range(int(duration * 20) + 1):
        events.append((k / 20, "sweep", None))
    for k in range(int(duration * 12) + 1):
        for name in cameras:
            events.append((k / 12 + 0.003, "image", name))
    events.sort(key=lambda e: e[0])
    for t, kind, name in events:
        stamp = int(round(t * NS))
        poses.add("map", "base_link", stamp, ego_pose(t, speed))
        if kind == "sweep":
            pts, _ = lidar(ego_pose(t, speed), boxes, t)
            yield poses, Sweep(stamp_ns=stamp, frame_id="lidar", points=pts), None
        else:
            image = render(ego_pose(t, speed) @ camera_T_base(cameras[name]), boxes, t)
            if name == bad_size:
                image = image[:-bad_rows]
            calib = None if name == drop_info else calibration(name)
            yield poses, CameraFrame(stamp_ns=stamp, camera=name, frame_id=name, image=image), calib


def _run_builder(window: WindowConfig, *, after_frame=None, passes: int = 1, process_during: bool = True,
                 grid: GridConfig = GridConfig(), flow: FlowConfig = FlowConfig(), **stream_args):
    """Labels a stream through a builder; ``after_frame(builder, frame)`` may add input after each camera frame.
    ``passes`` > 1 plays the stream again (time jumps back, as a looping bag, and the builder is told so, as its
    pose gate does); ``process_during`` False labels nothing until the end (a labeller that fell behind)."""
    config = LabelsConfig(window=window, flow=flow)
    builder = None
    windows = []
    events = ((p, event) for p in range(passes) for event in _stream(**stream_args))
    last_pass = 0
    for this_pass, (poses, item, calib) in events:
        if this_pass != last_pass:
            builder.time_jump()
            last_pass = this_pass
        if builder is None:
            labeler = SweepLabeler(config, grid, flow=DisFlow(preset="ultrafast", scale=flow.scale))
            builder = WindowBuilder(config=config, grid=grid, poses=poses, labeler=labeler,
                                    cameras=tuple(stream_args["cameras"]), map_frame="map", base_frame="base_link")
        if isinstance(item, Sweep):
            builder.add_sweep(item)
        else:
            if calib is not None:
                builder.add_calibration(calib)
            builder.add_camera_frame(item)
            if after_frame is not None:
                after_frame(builder, item)
        if process_during:
            windows += builder.process()
    windows += builder.process() + builder.finish()
    return builder, windows


SHORT_WINDOW = WindowConfig(frame_offsets=(0.0, -0.25, 0.25), input_offsets=(-0.25, 0.0), stride=0.25)


def test_builder_emits_windows_in_current_frame():
    builder, windows = _run_builder(SHORT_WINDOW, duration=1.0, speed=4.0, cameras={"cam_left": np.pi / 2})
    assert len(windows) >= 2
    w = windows[0]
    assert w.num_frames == 3
    assert list(np.round(w.frame_offsets, 2)) == [0.0, -0.25, 0.25]
    assert w.frame_stamps_ns[1] - w.frame_stamps_ns[0] == -int(0.25 * NS)
    # The static wall (y ~ 8.7 m face) lies at the same place in every frame once moved to the current ego frame.
    for k in range(w.num_frames):
        pts = w.frame_points[k]
        wall = pts[(pts[:, 1] > 8.4) & (pts[:, 1] < 9.0) & (pts[:, 2] > 0.5)]
        assert len(wall) > 50
        assert abs(np.median(wall[:, 1]) - 8.7) < 0.05
    assert builder.stats.windows == len(windows)
    # the first window lacks its past frame (bag start): counted, not silent
    assert builder.stats.skipped_missing_sweep >= 1
    assert set(np.unique(np.concatenate(w.frame_masks))) <= {STATIC, DYNAMIC, IGNORE}


def test_later_loss_frames_keep_points_beyond_the_grid_by_the_target_margin():
    small = GridConfig(x_range=(-6.0, 6.0), y_range=(-6.0, 6.0), z_range=(-3.0, 2.0), cell_size=0.25)
    window = dataclasses.replace(SHORT_WINDOW, target_margin=4.0)
    _, windows = _run_builder(window, grid=small, duration=1.0, speed=4.0, cameras={"cam_left": np.pi / 2})
    w = windows[0]
    # The current frame and the model's inputs stay on the grid: only they are predicted from and scored.
    assert small.in_crop(w.frame_points[0]).all() and all(small.in_crop(p).all() for p in w.input_points)
    for k in range(1, w.num_frames):
        pts = w.frame_points[k]
        assert small.grown(4.0).in_crop(pts).all() and len(w.frame_masks[k]) == len(pts)
        # The wall's face at y ~ 8.7 m, outside the grid, is kept in the later frames, labelled.
        wall = (pts[:, 1] > 8.4) & (pts[:, 1] < 9.0) & (pts[:, 2] > 0.5)
        assert wall.sum() > 50 and (w.frame_masks[k][wall] != IGNORE).any()
    with pytest.raises(ValueError, match="target_margin"):
        WindowConfig(target_margin=20.0, label_margin=16.0)
    # Cut back to the grid at training time (loss.target_margin = 0), the window is the one labelled without a margin.
    _, unmargined = _run_builder(dataclasses.replace(SHORT_WINDOW, target_margin=0.0), grid=small, duration=1.0,
                                 speed=4.0, cameras={"cam_left": np.pi / 2})
    cut = TrainingSample.from_window(w).loss_frames_within(small).window
    for k in range(w.num_frames):
        np.testing.assert_array_equal(cut.frame_points[k], unmargined[0].frame_points[k])
        np.testing.assert_array_equal(cut.frame_masks[k], unmargined[0].frame_masks[k])
    assert sum(map(len, cut.frame_points)) < sum(map(len, w.frame_points))


def test_builder_counts_missing_camera_info_and_bad_size():
    builder, windows = _run_builder(SHORT_WINDOW, duration=0.8, speed=2.0,
                                    cameras={"cam_left": np.pi / 2, "cam_front": 0.0, "cam_back": np.pi},
                                    drop_info="cam_front", bad_size="cam_back")
    assert windows, "windows are still produced from the good camera"
    assert builder.stats.camera_missing_info > 0
    assert builder.stats.camera_bad_frame > 0
    assert "says 320x180" in builder.stats.last_problem or "no camera info" in builder.stats.last_problem


def test_a_frame_one_row_short_is_refused_on_shrunk_images_too():
    # 179 rows against the camera info's 180: both are 90 rows shrunk by 2, so the full size decides
    builder, windows = _run_builder(SHORT_WINDOW, duration=0.8, speed=2.0,
                                    cameras={"cam_left": np.pi / 2, "cam_back": np.pi}, bad_size="cam_back",
                                    bad_rows=1, flow=FlowConfig(max_sweep_pixels=10_000))
    assert windows and builder.stats.camera_bad_frame > 0
    assert "is 320x179 but its CameraInfo says 320x180" in builder.stats.last_problem


def test_a_frame_that_does_not_decode_is_counted_once_and_dropped():
    corrupt = []

    def undecodable(reduction):
        raise ValueError("CompressedImage data could not be decoded")

    def add_corrupt(builder, frame):
        if frame.camera == "cam_left" and not corrupt:  # one broken frame 5 ms after the first
            corrupt.append(CameraFrame(frame.stamp_ns + 5_000_000, frame.camera, frame.frame_id, decode=undecodable))
            builder.add_camera_frame(corrupt[0])

    builder, windows = _run_builder(SHORT_WINDOW, duration=1.0, speed=4.0, cameras={"cam_left": np.pi / 2},
                                    after_frame=add_corrupt)
    assert corrupt and builder.stats.camera_bad_frame == 1 and "frame dropped" in builder.stats.last_problem
    assert all(f is not corrupt[0] for f in builder._frames.get("cam_left", []))
    assert windows, "the camera's other frames still label windows"


@pytest.mark.parametrize("delay_s, expected", [(0.0, ("a", "b")), (0.02, ("b", "c"))])
def test_camera_delay_pairs_and_poses_images_at_their_exposure(delay_s, expected):
    # A sweep at 1 s; frames stamped at 0.99, 1.015 and 1.1 s. A driver that stamps 20 ms after exposure makes the
    # second frame (exposed at 0.995 s) the one nearest the sweep.
    config = LabelsConfig(window=WindowConfig(camera_delay=delay_s))
    builder = WindowBuilder(config=config, grid=GridConfig(), poses=PoseBuffer(), cameras=("cam",))
    frames = {name: CameraFrame(stamp, "cam", "cam", np.zeros((8, 8, 3), np.uint8))
              for name, stamp in (("a", 990_000_000), ("b", 1_015_000_000), ("c", 1_100_000_000))}
    for frame in frames.values():
        builder.add_camera_frame(frame)
    pair = builder._camera_pair_frames("cam", 1_000_000_000)
    assert pair == tuple(frames[name] for name in expected)
    assert builder._exposure_ns(frames["b"]) == 1_015_000_000 - round(delay_s * 1e9)
    with pytest.raises(ValueError, match="camera_delay"):
        WindowConfig(camera_delay=2.0)


def test_pairs_carry_the_pose_rates_and_the_rolling_shutter_readout():
    pairs = []

    def capture(builder, frame):
        if not pairs:
            wrapped = builder.labeler.label

            def label(points, cameras, **kwargs):
                pairs.extend(cameras)
                return wrapped(points, cameras, **kwargs)

            builder.labeler.label = label
            pairs.append(None)

    window = dataclasses.replace(SHORT_WINDOW, rolling_shutter=0.02)
    _run_builder(window, duration=1.0, speed=4.0, cameras={"cam_left": np.pi / 2}, after_frame=capture)
    pairs = [p for p in pairs if p is not None]
    assert pairs and all(p.readout_s == 0.02 for p in pairs)
    for p in pairs:
        # driving along +x at 4 m/s: the camera's view of the world (T_cam_ref) slides back by 4 m/s
        for T, rate in ((p.T_cam0_ref, p.T_cam0_rate), (p.T_cam1_ref, p.T_cam1_rate)):
            assert np.allclose(rate[:3, :3], 0.0, atol=1e-9)
            assert np.allclose(rate[:3, 3], T[:3, :3] @ np.array([-4.0, 0.0, 0.0]), atol=1e-6)
    with pytest.raises(ValueError, match="rolling_shutter"):
        WindowConfig(rolling_shutter=0.2)


def _capture_pairs(pairs):
    """``after_frame`` that records every camera pair the builder labels into ``pairs``."""
    def capture(builder, frame):
        if not getattr(builder.labeler, "captured", False):
            wrapped = builder.labeler.label

            def label(points, cameras, **kwargs):
                pairs.extend(cameras)
                return wrapped(points, cameras, **kwargs)

            builder.labeler.label = label
            builder.labeler.captured = True
    return capture


def test_a_rig_with_more_pixels_than_the_flow_takes_is_labelled_on_shrunk_images():
    cameras = {"cam_left": np.pi / 2, "cam_front": 0.0}
    full_pairs, half_pairs = [], []
    _, full = _run_builder(SHORT_WINDOW, duration=1.0, speed=4.0, cameras=cameras, after_frame=_capture_pairs(full_pairs))
    # two 320 x 180 flows at full scale are 115,200 px; at most 30,000 halves both cameras, whose flow is then
    # as large as the first run's at half scale
    _, half = _run_builder(SHORT_WINDOW, duration=1.0, speed=4.0, cameras=cameras,
                           flow=FlowConfig(scale=1.0, max_sweep_pixels=30_000), after_frame=_capture_pairs(half_pairs))
    assert full_pairs and all(p.calibration.width == WIDTH and p.image0.shape == (HEIGHT, WIDTH, 3)
                              for p in full_pairs)
    assert half_pairs and all(p.image0.shape == p.image1.shape == (HEIGHT // 2, WIDTH // 2, 3) for p in half_pairs)
    for p in half_pairs:
        np.testing.assert_allclose(p.calibration.K, reduced_calibration(calibration(p.calibration.camera), 2).K)
    # the same windows, labelled alike
    assert full and [list(w.frame_stamps_ns) for w in full] == [list(w.frame_stamps_ns) for w in half]
    for a, b in zip(full, half):
        assert np.mean(a.frame_masks[0] == DYNAMIC) > 0.1  # the moving box
        # the pixel settings follow the camera's own pixels: the same flow resolution gives the same labels
        assert np.mean(a.frame_masks[0] == b.frame_masks[0]) > 0.99


def test_without_the_cameras_own_pixels_a_shrunk_camera_would_see_less_motion(monkeypatch):
    """The check of the test above can fail: the thresholds left in shrunk pixels label other points."""
    cameras = {"cam_left": np.pi / 2, "cam_front": 0.0}
    shrunk = FlowConfig(scale=1.0, max_sweep_pixels=30_000)
    _, kept = _run_builder(SHORT_WINDOW, duration=1.0, speed=4.0, cameras=cameras, flow=shrunk)
    monkeypatch.setattr(MaskConfig, "in_pixels_of", lambda self, reduction: self)
    _, unscaled = _run_builder(SHORT_WINDOW, duration=1.0, speed=4.0, cameras=cameras, flow=shrunk)
    assert kept and len(kept) == len(unscaled)
    assert np.mean(kept[0].frame_masks[0] == unscaled[0].frame_masks[0]) < 0.95


def test_builder_counts_missing_poses():
    config = LabelsConfig(window=SHORT_WINDOW)
    poses = PoseBuffer()
    poses.add_static("base_link", "lidar", se3())
    builder = WindowBuilder(config=config, grid=GridConfig(), poses=poses, cameras=(),
                            labeler=SweepLabeler(config, GridConfig(), flow=DisFlow()))
    for k in range(12):
        builder.add_sweep(Sweep(stamp_ns=k * NS // 20, frame_id="lidar", points=np.zeros((10, 4), np.float32)))
        assert builder.process() == []
    builder.finish()
    assert builder.stats.skipped_missing_pose >= 1
    assert "no pose" in builder.stats.last_problem


def test_builder_backlog_skips_oldest():
    config = LabelsConfig(window=WindowConfig(frame_offsets=(0.0,), input_offsets=(0.0,), stride=0.05,
                                              max_backlog=2))
    poses = PoseBuffer()
    poses.add_static("base_link", "lidar", se3())
    builder = WindowBuilder(config=config, grid=GridConfig(), poses=poses, cameras=(),
                            labeler=SweepLabeler(config, GridConfig(), flow=DisFlow()))
    for k in range(40):
        stamp = k * NS // 20
        poses.add("map", "base_link", stamp, ego_pose(k / 20, 1.0))
        builder.add_sweep(Sweep(stamp_ns=stamp, frame_id="lidar", points=np.ones((10, 4), np.float32)))
    windows = builder.process()  # labelling ran late: only the newest backlog survives
    # the 2 backlog windows plus those not yet due (within 3 camera tolerances = 0.18 s of the newest sweep)
    assert len(windows) <= 2 + 4
    assert windows[-1].stamp_ns == 38 * NS // 20  # the newest sweep waits one sweep tolerance for a nearer one
    assert builder.stats.skipped_backlog >= 30
    assert len(builder._sweeps) <= config.window.max_sweeps


def _write_bag(path, duration: float, *, speed: float) -> None:
    from selfsup_motion_ros.core.types import BoxSet, TrackedBox
    from selfsup_motion_ros.data.bag import BagWriter

    boxes = scene()
    camera, yaw = "cam_front_left", np.pi / 2
    events = [(k / 20, "sweep") for k in range(int(duration * 20) + 1)]
    events += [(k / 12 + 0.003, "image") for k in range(int(duration * 12) + 1)]
    events.sort()
    with BagWriter(path) as bag:
        bag.write_static_transforms({"lidar_top": se3(), camera: camera_T_base(yaw)}, stamp_ns=0)
        bag.write_camera_info(stamp_ns=0, calibration=calibration(camera))
        for t, kind in events:
            stamp = int(round(t * NS))
            bag.write_ego_pose(stamp_ns=stamp, T_map_base=ego_pose(t, speed))
            if kind == "sweep":
                pts, _ = lidar(ego_pose(t, speed), boxes, t)
                bag.write_sweep(Sweep(stamp_ns=stamp, frame_id="lidar_top", points=pts))
                gt = [TrackedBox(instance_id=str(b.ident), category="vehicle.car" if b.ident == 2 else "static",
                                 T_frame_box=se3(translation=b.centre_at(t)), size=b.size, velocity=b.velocity)
                      for b in boxes]
                bag.write_boxes(BoxSet(stamp_ns=stamp, frame_id="map", boxes=gt))
            else:
                image = render(ego_pose(t, speed) @ camera_T_base(yaw), boxes, t)
                bag.write_camera_frame(CameraFrame(stamp_ns=stamp, camera=camera, frame_id=camera, image=image))


def test_moving_recall_is_counted_by_box_speed():
    # points: background, two walkers at 1.5 m/s, a cyclist at 3 m/s, three car points at 6 m/s (one unlabelled)
    speed = np.array([0.0, 1.5, 1.5, 3.0, 6.0, 6.0, 6.0])
    mask = np.array([STATIC, DYNAMIC, STATIC, DYNAMIC, DYNAMIC, STATIC, IGNORE], np.int8)
    instance = np.array(["", "w", "w", "c", "car", "car", "car"], dtype=object)
    quality = LabelQuality()
    quality.add(mask, np.full(7, NO_PIECE, np.int32), instance, speed > 1.0, speed)
    summary = quality.summary()
    assert summary["moving_recall"] == pytest.approx(3 / 5)
    assert summary["moving_recall_fast"] == pytest.approx(2 / 3)  # over 2 m/s
    assert summary["moving_recall_by_speed"] == pytest.approx({"under 2 m/s": 0.5, "2-5 m/s": 1.0, "over 5 m/s": 0.5})


def test_precision_and_recall_are_counted_by_range():
    # near (5 m): a moving point found, a static one called dynamic; 15 m: a moving point missed; 40 m: a moving
    # point found and an unlabelled moving one (in neither count); no point at 20-32 m
    range_m = np.array([5.0, 5.0, 15.0, 40.0, 40.0])
    moving = np.array([True, False, True, True, True])
    mask = np.array([DYNAMIC, DYNAMIC, STATIC, DYNAMIC, IGNORE], np.int8)
    quality = LabelQuality()
    quality.add(mask, np.full(5, NO_PIECE, np.int32), np.array(["a", "", "b", "c", "c"], dtype=object), moving,
                np.where(moving, 3.0, 0.0), range_m=range_m)
    summary = quality.summary()
    assert summary["dynamic_precision_by_range"] == pytest.approx(
        {"under 10 m": 0.5, "10-20 m": np.nan, "20-32 m": np.nan, "over 32 m": 1.0}, nan_ok=True)
    assert summary["moving_recall_by_range"] == pytest.approx(
        {"under 10 m": 1.0, "10-20 m": 0.0, "20-32 m": np.nan, "over 32 m": 1.0}, nan_ok=True)
    assert summary["moving_recall"] == pytest.approx(2 / 3)


def test_label_command_with_no_window_says_so_and_leaves_no_window_file(tmp_path, capsys):
    import yaml

    from selfsup_motion_ros.cli import main

    bag = tmp_path / "scene_bag"
    _write_bag(bag, 1.0, speed=3.0)
    config = tmp_path / "labels.yaml"  # a window needs a sweep 5 s on: none in a 1 s bag
    config.write_text(yaml.safe_dump({"labels": {"window": {"frame_offsets": [0.0, 5.0], "input_offsets": [0.0]}}}))
    out = tmp_path / "out"
    assert main(["label", str(bag), "--out", str(out), "--config", str(config)]) == 1
    assert "error: no window labelled" in capsys.readouterr().err
    assert not (out / "windows.sqlite").exists() and not any(p.name.startswith(".") for p in out.iterdir())


def test_label_command_on_a_bag(tmp_path):
    import json

    import yaml

    from selfsup_motion_ros.cli import main
    from selfsup_motion_ros.labels.window import LabelledWindow
    from selfsup_motion_ros.training.replay_buffer import ReplayBuffer

    bag = tmp_path / "scene_bag"
    _write_bag(bag, 1.0, speed=3.0)
    config = tmp_path / "labels.yaml"
    config.write_text(yaml.safe_dump({"labels": {
        "flow": {"dis_preset": "medium", "scale": 1.0},
        "window": {"frame_offsets": [0.0, -0.25, 0.25], "input_offsets": [-0.25, 0.0], "stride": 0.25}}}))
    out, pictures = tmp_path / "out", tmp_path / "pictures"
    rc = main(["label", str(bag), "--out", str(out), "--config", str(config), "--report", "--pictures",
               str(pictures), "--pictures-every", "2"])
    assert rc == 0
    summary = json.loads((out / "label_summary.json").read_text())
    assert summary["windows"] >= 2 and 0 < summary["dynamic_fraction"] < 1
    assert sorted(p.name for p in out.iterdir() if p.name.startswith(".")) == []  # no partial file left
    quality = summary["quality"]
    assert quality["sweeps"] >= 3 and quality["sweeps_without_ground_truth"] == 0
    assert quality["moving_recall"] > 0.7 and quality["static_precision"] > 0.97
    assert quality["piece_purity"] > 0.9
    assert set(quality["moving_recall_by_speed"]) == {"under 2 m/s", "2-5 m/s", "over 5 m/s"}
    assert quality["moving_recall_by_speed"]["over 5 m/s"] == quality["moving_recall"]  # one car, at 6 m/s
    assert set(summary["seconds_per_labelled_sweep"]) >= {"flow", "slic"}
    buffer = ReplayBuffer(out / "windows.sqlite", readonly=True)
    try:
        assert len(buffer) == summary["windows"]
        window = LabelledWindow.from_bytes(buffer.get(buffer.latest_seq()).payload)
        assert window.num_frames == 3 and len(window.input_points) == 2
    finally:
        buffer.close()
    names = sorted(p.name for p in pictures.iterdir())
    assert any(n.endswith("_bev.png") for n in names) and any(n.endswith("_cam_front_left.png") for n in names)


class _SlowLabeler:
    """Stands in for SweepLabeler: labels every point static after a delay, like a labeller slower than the data."""

    def __init__(self, delay_s: float) -> None:
        self.delay_s = delay_s
        self.calls = 0

    def label(self, points, cameras, *, lidar_origin, keep_debug=False):
        import time

        from selfsup_motion_ros.labels.pipeline import SweepLabels

        time.sleep(self.delay_s)
        self.calls += 1
        n = len(points)
        return SweepLabels(mask=np.zeros(n, np.int8), pieces=np.full(n, -1, np.int32), ground=np.zeros(n, bool),
                           seen=np.ones(n, bool), cameras=[])


def test_builder_keeps_up_live_by_skipping_oldest():
    import threading
    import time

    config = LabelsConfig(window=WindowConfig(frame_offsets=(0.0,), input_offsets=(0.0,), stride=0.05,
                                              max_backlog=1))
    poses = PoseBuffer()
    poses.add_static("base_link", "lidar", se3())
    for k in range(200):
        poses.add("map", "base_link", k * NS // 20, ego_pose(k / 20, 1.0))
    labeler = _SlowLabeler(delay_s=0.05)
    builder = WindowBuilder(config=config, grid=GridConfig(), poses=poses, cameras=(), labeler=labeler)
    windows, done = [], threading.Event()

    def feed():  # sweeps arrive far faster than the labeller (~5 ms apart in wall time, 50 ms to label)
        for k in range(120):
            builder.add_sweep(Sweep(stamp_ns=k * NS // 20, frame_id="lidar", points=np.ones((5, 4), np.float32)))
            time.sleep(0.005)
        done.set()

    feeder = threading.Thread(target=feed)
    feeder.start()
    while not done.is_set():
        windows += builder.process()
    feeder.join()
    windows += builder.finish()
    stats = builder.stats
    assert stats.skipped_backlog > 10, stats
    assert len(windows) == labeler.calls == stats.windows
    assert len(windows) + stats.skipped() == 120
    stamps = [w.stamp_ns for w in windows]
    assert stamps == sorted(stamps)


def test_builder_removes_ego_points_in_the_lidar_frame():
    config = LabelsConfig(window=WindowConfig(frame_offsets=(0.0,), input_offsets=(0.0,), stride=0.05))
    poses = PoseBuffer()
    # nuScenes-like mount: LiDAR 0.94 m ahead of the rear axle, 1.84 m up, x to the right (yaw -90 deg)
    poses.add_static("base_link", "lidar", se3(yaw_to_rotation(-np.pi / 2), np.array([0.94, 0.0, 1.84])))
    for k in range(3):
        poses.add("map", "base_link", k * NS // 20, ego_pose(k / 20, 0.0))
    builder = WindowBuilder(config=config, grid=GridConfig(), poses=poses, cameras=(),
                            labeler=_SlowLabeler(delay_s=0.0))
    points = np.array([[0.5, 2.0, -0.8, 1.0],    # on the bonnet: inside the ego box of the LiDAR frame
                       [-3.0, 6.0, -1.8, 2.0]], np.float32)  # 6 m ahead, 3 m left, on the ground
    for k in range(3):
        builder.add_sweep(Sweep(stamp_ns=k * NS // 20, frame_id="lidar", points=points))
    windows = builder.process() + builder.finish()
    assert windows
    assert np.allclose(windows[0].frame_points[0], [[6.94, 3.0, 0.04, 2.0]], atol=1e-5)


def test_a_camera_frame_from_the_future_is_rejected_and_labelling_goes_on():
    cameras = {"cam_left": np.pi / 2}
    _, clean = _run_builder(SHORT_WINDOW, duration=1.0, speed=4.0, cameras=cameras)
    injected = []

    def one_frame_an_hour_ahead(builder, frame):  # a bad camera clock, once
        if not injected and frame.stamp_ns > 0.3 * NS:
            injected.append(frame.stamp_ns)
            builder.add_camera_frame(CameraFrame(stamp_ns=frame.stamp_ns + 3600 * NS, camera=frame.camera,
                                                 frame_id=frame.frame_id, image=frame.image))

    builder, windows = _run_builder(SHORT_WINDOW, after_frame=one_frame_an_hour_ahead, duration=1.0, speed=4.0,
                                    cameras=cameras)
    assert injected and builder.stats.camera_future_stamp == 1
    assert len(windows) == len(clean) >= 2


def test_a_camera_frame_sent_twice_is_counted_once_and_the_camera_kept():
    cameras = {"cam_left": np.pi / 2}
    clean_builder, clean = _run_builder(SHORT_WINDOW, duration=1.0, speed=4.0, cameras=cameras)
    doubled = []

    def every_frame_twice(builder, frame):  # a driver that re-sends each frame with the same stamp
        doubled.append(frame.stamp_ns)
        builder.add_camera_frame(frame)

    builder, windows = _run_builder(SHORT_WINDOW, after_frame=every_frame_twice, duration=1.0, speed=4.0,
                                    cameras=cameras)
    assert builder.stats.camera_duplicate_frame == len(doubled) > 0
    assert builder.stats.camera_missing_frames == clean_builder.stats.camera_missing_frames
    assert len(windows) == len(clean) >= 2
    for got, want in zip(windows, clean):
        assert np.array_equal(got.frame_masks[0], want.frame_masks[0])


def test_a_time_jump_first_completes_the_windows_its_pass_allows():
    """A labeller that fell behind (no process() during the pass) and then sees the bag loop: the old pass's windows
    are still made, as at the end of a stream, and the new pass's follow."""
    cameras = {"cam_left": np.pi / 2}
    _, one_pass = _run_builder(SHORT_WINDOW, process_during=False, duration=1.0, speed=4.0, cameras=cameras)
    builder, two_passes = _run_builder(SHORT_WINDOW, passes=2, process_during=False, duration=1.0, speed=4.0,
                                       cameras=cameras)
    assert builder.stats.time_jumps == 1 and len(one_pass) >= 2
    assert [w.stamp_ns for w in two_passes] == [w.stamp_ns for w in one_pass] * 2
