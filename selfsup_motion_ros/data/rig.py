"""What a bag's rig is, read from the bag itself, and what a configuration will do with it (``selfsup-motion
rig-check``): LiDAR and camera streams with their frames, rates, sizes and mounts (from /tf_static and CameraInfo),
the clock offsets between streams (camera and pose stamps against the sweeps, bag write time against header stamp),
and the configuration's view: topics found or missing, frames connected, the grid crop and ego boxes on the sweeps,
the loss and input offsets against the LiDAR period.

Only the first ``seconds`` of the bag are read; images are not decoded.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from selfsup_motion_ros.adapters.camera_info import camera_info_to_calibration
from selfsup_motion_ros.adapters.msg_types import stamp_to_ns
from selfsup_motion_ros.adapters.pointcloud2 import pointcloud2_to_sweep
from selfsup_motion_ros.adapters.transforms import tf_message_to_transforms
from selfsup_motion_ros.config import Config
from selfsup_motion_ros.core.geometry import transform_points
from selfsup_motion_ros.core.pose_buffer import PoseBuffer
from selfsup_motion_ros.core.reduction import reduced_size
from selfsup_motion_ros.core.types import NS_PER_S
from selfsup_motion_ros.data.bag import CAMERA_INFO, COMPRESSED_IMAGE, IMAGE, POINTCLOUD2, TF_MESSAGE, BagReader


@dataclass(frozen=True)
class Mount:
    """A sensor frame's pose in base_link: translation (x, y, z) [m], roll / pitch / yaw [deg] (extrinsic xyz)."""

    translation: tuple[float, float, float]
    rpy_deg: tuple[float, float, float]

    @classmethod
    def of(cls, T_base_sensor: np.ndarray) -> Mount:
        rpy = Rotation.from_matrix(T_base_sensor[:3, :3]).as_euler("xyz", degrees=True)
        return cls(tuple(float(v) for v in T_base_sensor[:3, 3]), tuple(float(v) for v in rpy))


@dataclass
class LidarStream:
    """One PointCloud2 topic: frame, rate [Hz] from header stamps, median points per sweep, beams (distinct ``ring``
    values, None without a ring field), elevation of the points in the sensor frame (1st-99th percentile) [deg],
    mount in base_link (None when /tf_static does not connect the frame), median write lag (bag time - stamp) [ms].
    """

    topic: str
    frame_id: str
    sweeps: int
    rate_hz: float
    points: int
    beams: int | None
    elevation_deg: tuple[float, float]
    mount: Mount | None
    write_lag_ms: float


@dataclass
class CameraStream:
    """One image topic: camera name (the config's, else the frame id), frame, transport, rate [Hz], size and focal
    length fx [px] from its CameraInfo (None without one), distortion model and largest |D|, mount in base_link and
    its viewing yaw [deg] (the optical axis in base_link's x-y plane), median stamp offset to the nearest sweep
    [ms], median write lag [ms], whether the config names it."""

    topic: str
    camera: str
    frame_id: str
    transport: str
    images: int
    rate_hz: float
    size: tuple[int, int] | None
    fx: float | None
    distortion: str
    max_abs_distortion: float
    mount: Mount | None
    viewing_yaw_deg: float | None
    offset_to_sweep_ms: float | None
    write_lag_ms: float
    configured: bool


@dataclass
class PoseStream:
    """One dynamic /tf edge parent -> child: rate [Hz], median stamp offset to the nearest sweep [ms], and how much
    later than each sweep the bag holds a pose at or after that sweep's stamp [ms] (median; > 0: poses are written
    after the sweeps, as with a localisation that publishes with latency)."""

    parent: str
    child: str
    transforms: int
    rate_hz: float
    offset_to_sweep_ms: float | None
    pose_after_sweep_ms: float | None


@dataclass
class RigReport:
    """``inspect_rig``'s result: the streams of the first ``seconds_read`` of the bag and the config's view
    (``findings``: one line each, ``problems``: the lines that stop the offline tools or the nodes)."""

    bag: str
    seconds_read: float
    lidars: list[LidarStream] = field(default_factory=list)
    cameras: list[CameraStream] = field(default_factory=list)
    poses: list[PoseStream] = field(default_factory=list)
    static_frames: list[tuple[str, str]] = field(default_factory=list)
    findings: list[str] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)


def _rate_hz(stamps: list[int]) -> float:
    if len(stamps) < 2:
        return 0.0
    gaps = np.diff(np.sort(np.asarray(stamps, np.int64)))
    gaps = gaps[gaps > 0]
    return float(NS_PER_S / np.median(gaps)) if len(gaps) else 0.0


def _offset_to_nearest_ms(stamps: list[int], references: np.ndarray) -> float | None:
    """Median signed offset [ms] of each stamp from the nearest reference stamp (sorted)."""
    if not stamps or not len(references):
        return None
    s = np.asarray(stamps, np.int64)
    i = np.clip(np.searchsorted(references, s), 1, max(len(references) - 1, 1))
    before, after = references[i - 1], references[np.minimum(i, len(references) - 1)]
    nearest = np.where(np.abs(s - before) <= np.abs(s - after), before, after)
    return float(np.median(s - nearest) / 1e6)


def _median_ms(values: list[int]) -> float:
    return float(np.median(values) / 1e6) if values else float("nan")


def inspect_rig(bag: str | Path, config: Config, *, seconds: float = 10.0) -> RigReport:
    """Read the first ``seconds`` of ``bag`` and describe its rig and what ``config`` will do with it.

    Raises:
        FileNotFoundError / ValueError: the bag cannot be read.
    """
    topics = config.topics.in_root()
    configured_images = {c.image_topic: c for c in topics.cameras}
    configured_infos = {c.info_topic: c for c in topics.cameras}
    poses = PoseBuffer(history_s=max(seconds, 1.0) + 5.0)
    sweep_stamps: dict[str, list[int]] = defaultdict(list)
    sweep_lags: dict[str, list[int]] = defaultdict(list)
    sweep_log: dict[str, list[int]] = defaultdict(list)
    sweep_frame: dict[str, str] = {}
    sweep_points: dict[str, list[int]] = defaultdict(list)
    sample_sweep: dict[str, np.ndarray] = {}
    rings: dict[str, set[int] | None] = {}
    image_stamps: dict[str, list[int]] = defaultdict(list)
    image_lags: dict[str, list[int]] = defaultdict(list)
    image_frame: dict[str, str] = {}
    image_transport: dict[str, str] = {}
    infos: dict[str, object] = {}  # info topic -> CameraCalibration
    edge_stamps: dict[tuple[str, str], list[int]] = defaultdict(list)
    edge_log: dict[tuple[str, str], list[tuple[int, int]]] = defaultdict(list)  # (stamp, bag time)
    static_edges: list[tuple[str, str]] = []
    with BagReader(bag, topics=config.topics) as reader:
        kinds = reader.topic_types
        wanted = [t for t, k in kinds.items() if k in (POINTCLOUD2, IMAGE, COMPRESSED_IMAGE, CAMERA_INFO, TF_MESSAGE)]
        end_ns = reader.start_ns + int(seconds * NS_PER_S)
        for topic, log_ns, msg in reader.raw_messages(wanted):
            if log_ns > end_ns:
                break
            kind = kinds[topic]
            if kind == TF_MESSAGE:
                transforms = tf_message_to_transforms(msg)
                static = topic == topics.tf_static
                poses.add_transforms(transforms, static=static)
                for t in transforms:
                    if static:
                        static_edges.append((t.parent_frame, t.child_frame))
                    else:
                        edge_stamps[(t.parent_frame, t.child_frame)].append(t.stamp_ns)
                        edge_log[(t.parent_frame, t.child_frame)].append((t.stamp_ns, log_ns))
            elif kind == POINTCLOUD2:
                sweep = pointcloud2_to_sweep(msg)
                sweep_stamps[topic].append(sweep.stamp_ns)
                sweep_lags[topic].append(log_ns - sweep.stamp_ns)
                sweep_log[topic].append(log_ns)
                sweep_frame[topic] = sweep.frame_id
                sweep_points[topic].append(len(sweep.points))
                sample_sweep.setdefault(topic, np.asarray(sweep.points[:, :3], np.float64))
                if sweep.ring is not None:
                    rings.setdefault(topic, set()).update(np.unique(sweep.ring).tolist())
                else:
                    rings[topic] = None
            elif kind == CAMERA_INFO:
                camera = configured_infos[topic].name if topic in configured_infos else None
                infos.setdefault(topic, camera_info_to_calibration(msg, camera=camera))
            else:
                stamp = stamp_to_ns(msg.header.stamp)
                image_stamps[topic].append(stamp)
                image_lags[topic].append(log_ns - stamp)
                image_frame[topic] = msg.header.frame_id
                image_transport[topic] = "compressed" if kind == COMPRESSED_IMAGE else "raw"
        read_ns = min(end_ns, reader.end_ns) - reader.start_ns
    report = RigReport(bag=str(bag), seconds_read=read_ns / NS_PER_S, static_frames=sorted(set(static_edges)))
    base = topics.base_frame

    def mount_of(frame: str) -> tuple[Mount | None, np.ndarray | None]:
        try:  # static edges hold at any stamp; a chain through a dynamic one is no mount
            T = poses.lookup(base, frame, 0)
        except ValueError:
            return None, None
        return Mount.of(T), T

    for topic in sorted(sweep_stamps):
        pts = sample_sweep[topic]
        r = np.hypot(pts[:, 0], pts[:, 1])
        elevation = np.degrees(np.arctan2(pts[:, 2], np.maximum(r, 1e-6)))
        mount, _ = mount_of(sweep_frame[topic])
        ring = rings.get(topic)
        report.lidars.append(LidarStream(
            topic=topic, frame_id=sweep_frame[topic], sweeps=len(sweep_stamps[topic]),
            rate_hz=_rate_hz(sweep_stamps[topic]), points=int(np.median(sweep_points[topic])),
            beams=len(ring) if ring else None,
            elevation_deg=(float(np.percentile(elevation, 1)), float(np.percentile(elevation, 99))) if len(pts)
            else (float("nan"), float("nan")),
            mount=mount, write_lag_ms=_median_ms(sweep_lags[topic])))
    lidar_ref = np.sort(np.asarray(sweep_stamps.get(topics.lidar, []), np.int64))

    info_by_frame = {c.frame_id: (t, c) for t, c in infos.items()}
    for topic in sorted(image_stamps):
        frame = image_frame[topic]
        cam = configured_images.get(topic)
        info = infos.get(cam.info_topic) if cam is not None else None
        if info is None and frame in info_by_frame:
            info = info_by_frame[frame][1]
        mount, T = mount_of(frame)
        yaw = None
        if T is not None:  # optical z axis (viewing direction) in base_link
            axis = T[:3, 2]
            yaw = float(np.degrees(np.arctan2(axis[1], axis[0])))
        d = np.asarray(info.D, np.float64) if info is not None else np.zeros(0)
        report.cameras.append(CameraStream(
            topic=topic, camera=cam.name if cam is not None else frame, frame_id=frame,
            transport=image_transport[topic], images=len(image_stamps[topic]), rate_hz=_rate_hz(image_stamps[topic]),
            size=(info.width, info.height) if info is not None else None,
            fx=float(info.K[0, 0]) if info is not None else None,
            distortion=(info.distortion_model or "none") if info is not None else "no CameraInfo",
            max_abs_distortion=float(np.abs(d).max()) if d.size else 0.0, mount=mount, viewing_yaw_deg=yaw,
            offset_to_sweep_ms=_offset_to_nearest_ms(image_stamps[topic], lidar_ref),
            write_lag_ms=_median_ms(image_lags[topic]), configured=cam is not None))

    lidar_log = dict(zip(sweep_stamps.get(topics.lidar, []), sweep_log.get(topics.lidar, [])))
    for (parent, child), stamps in sorted(edge_stamps.items()):
        after = []
        pairs = sorted(edge_log[(parent, child)])
        pose_stamps = np.asarray([s for s, _ in pairs], np.int64)
        pose_logs = np.asarray([lg for _, lg in pairs], np.int64)
        for stamp, log_ns in lidar_log.items():
            i = int(np.searchsorted(pose_stamps, stamp))
            if i < len(pose_stamps):  # the bag time of the first pose at or after the sweep
                after.append(int(pose_logs[i:].min()) - log_ns)
        report.poses.append(PoseStream(parent=parent, child=child, transforms=len(stamps), rate_hz=_rate_hz(stamps),
                                       offset_to_sweep_ms=_offset_to_nearest_ms(stamps, lidar_ref),
                                       pose_after_sweep_ms=_median_ms(after) if after else None))
    T_base_lidar = mount_of(sweep_frame[topics.lidar])[1] if topics.lidar in sweep_frame else None
    _config_view(report, config, sample=sample_sweep.get(topics.lidar), T_base_lidar=T_base_lidar)
    return report


def _config_view(report: RigReport, config: Config, *, sample: np.ndarray | None,
                 T_base_lidar: np.ndarray | None) -> None:
    """The findings (and problems) of what ``config`` does with the rig in ``report``: ``sample`` is one (N, 3)
    sweep of the configured LiDAR in its own frame, ``T_base_lidar`` its mount (None: unknown)."""
    topics, window, grid = config.topics.in_root(), config.labels.window, config.grid
    say, stop = report.findings.append, report.problems.append
    lidar = next((s for s in report.lidars if s.topic == topics.lidar), None)
    if lidar is None:
        stop(f"LiDAR: topics.lidar {topics.lidar} is not in the bag; its PointCloud2 topics: "
             f"{[s.topic for s in report.lidars] or 'none'} (set topics.lidar)")
    else:
        say(f"LiDAR: {lidar.topic} ({lidar.frame_id}, {lidar.rate_hz:.1f} Hz) is the model's input and the labels'")
        period = 1.0 / lidar.rate_hz if lidar.rate_hz > 0 else float("nan")
        for name, offsets in (("labels.window.frame_offsets", window.frame_offsets),
                              ("labels.window.input_offsets", window.input_offsets)):
            off = [o for o in offsets if abs(o - round(o / period) * period) > window.sweep_tolerance]
            if off:
                stop(f"{name} {list(offsets)}: {off} s fall between sweeps {period * 1e3:.0f} ms apart by more than "
                     f"labels.window.sweep_tolerance {window.sweep_tolerance} s")
        if lidar.mount is None:
            stop(f"frames: no /tf_static chain {topics.base_frame} -> {lidar.frame_id}: the sweeps cannot be placed "
                 f"(pose_unavailable); static frames in the bag: {report.static_frames or 'none'}")
        else:
            say(f"LiDAR mount: {lidar.mount.translation[2]:.2f} m above {topics.base_frame}, "
                f"yaw {lidar.mount.rpy_deg[2]:+.0f} deg")
    if not any(p.parent == topics.map_frame and p.child == topics.base_frame for p in report.poses):
        edges = [f"{p.parent} -> {p.child}" for p in report.poses] or "none"
        stop(f"poses: no dynamic /tf {topics.map_frame} -> {topics.base_frame} (topics.map_frame / base_frame); "
             f"the bag's /tf edges: {edges}")
    else:
        pose = next(p for p in report.poses if p.parent == topics.map_frame and p.child == topics.base_frame)
        if pose.pose_after_sweep_ms is not None and pose.pose_after_sweep_ms > 0:
            say(f"poses: written {pose.pose_after_sweep_ms:.0f} ms after their sweeps (median); the pose gate and "
                f"the offline readers wait for them")
    found = {c.topic for c in report.cameras}
    missing = [c.name for c in topics.cameras if c.image_topic not in found]
    used = [c for c in report.cameras if c.configured]
    say(f"cameras: {len(used)} of {len(topics.cameras)} configured found"
        + (f"; missing (labelled without them): {missing}" if missing else "")
        + (f"; in the bag, not configured (not used): {[c.topic for c in report.cameras if not c.configured]}"
           if len(used) < len(report.cameras) else ""))
    if not used:
        stop("cameras: none of the configured cameras is in the bag (topics.cameras): no pseudo labels")
    flow = config.labels.flow
    reduction = flow.sweep_reduction([c.size for c in used if c.size is not None])
    if reduction > 1:
        say(f"cameras: their flows would take more than labels.flow.max_sweep_pixels {flow.max_sweep_pixels:,} px a "
            f"sweep: every image is labelled shrunk by {reduction} (JPEGs decoded at that size)")
    for c in used:
        if c.size is None:
            stop(f"camera {c.camera}: no CameraInfo on its info topic: its images are dropped (camera_info_missing)")
            continue
        w, h = c.size
        flow_w, flow_h = flow.working_size(*reduced_size(w, h, reduction))
        say(f"camera {c.camera}: {w}x{h} at {c.rate_hz:.1f} Hz, optical flow at {flow_w}x{flow_h}"
            f" (labels.flow.scale {flow.scale}, max_width {flow.max_width or 'none'}"
            + (f", images shrunk by {reduction})" if reduction > 1 else ")"))
        if c.offset_to_sweep_ms is not None and abs(c.offset_to_sweep_ms) > window.camera_tolerance * 1e3:
            say(f"camera {c.camera}: its images are {c.offset_to_sweep_ms:+.0f} ms from the nearest sweep (median), "
                f"beyond labels.window.camera_tolerance {window.camera_tolerance} s: most sweeps get no image")
    if sample is not None and T_base_lidar is not None:
        pts = transform_points(T_base_lidar, sample)
        x, y, z = pts[:, 0], pts[:, 1], pts[:, 2]
        in_grid = grid.in_crop(pts)
        say(f"grid: x {list(grid.x_range)} y {list(grid.y_range)} z {list(grid.z_range)} m in {topics.base_frame}, "
            f"{grid.cell_size} m cells: {in_grid.mean():.0%} of a sweep's points inside")
        box = (*window.ego_x_range, *window.ego_y_range)
        on_box = (x >= box[0]) & (x <= box[1]) & (y >= box[2]) & (y <= box[3])
        say(f"ego box (labels.window): x {list(window.ego_x_range)} y {list(window.ego_y_range)} m in "
            f"{topics.base_frame}: removes {on_box.mean():.2%} of a sweep's points")
        near = (np.hypot(x, y) < 10.0) & ~on_box
        if near.sum() >= 20:
            say(f"ground: 5th percentile of z within 10 m at {np.percentile(z[near], 5):+.2f} m in "
                f"{topics.base_frame} (grid z from {grid.z_range[0]} m)")


def format_rig_report(report: RigReport) -> str:
    """The text ``rig-check`` prints."""
    def mount(m: Mount | None) -> str:
        if m is None:
            return "not in /tf_static"
        t, r = m.translation, m.rpy_deg
        return f"({t[0]:+.2f}, {t[1]:+.2f}, {t[2]:+.2f}) m, rpy ({r[0]:+.0f}, {r[1]:+.0f}, {r[2]:+.0f}) deg"

    lines = [f"bag: {report.bag} (first {report.seconds_read:.1f} s read)", "", "LiDAR:"]
    for s in report.lidars:
        beams = f"{s.beams} beams" if s.beams else "beams unknown (no ring field)"
        lines.append(f"  {s.topic}  frame {s.frame_id}  {s.rate_hz:.1f} Hz  {s.points} points/sweep  {beams}  "
                     f"elevation {s.elevation_deg[0]:+.1f}..{s.elevation_deg[1]:+.1f} deg  mount {mount(s.mount)}  "
                     f"write lag {s.write_lag_ms:+.1f} ms")
    lines += ["", "cameras:"]
    for c in report.cameras:
        size = f"{c.size[0]}x{c.size[1]}" if c.size else "size unknown"
        fx = f"fx {c.fx:.0f} px" if c.fx else ""
        offset = f"{c.offset_to_sweep_ms:+.1f} ms" if c.offset_to_sweep_ms is not None else "n/a"
        yaw = f"looking {c.viewing_yaw_deg:+.0f} deg" if c.viewing_yaw_deg is not None else ""
        lines.append(f"  {c.camera:<16} {c.topic} ({c.transport})  {size} {fx}  {c.rate_hz:.1f} Hz  "
                     f"distortion {c.distortion} (max |D| {c.max_abs_distortion:.3g})  {yaw}  "
                     f"to nearest sweep {offset}  write lag {c.write_lag_ms:+.1f} ms"
                     + ("" if c.configured else "  [not configured]"))
    lines += ["", "poses (/tf):"]
    for p in report.poses:
        offset = f"{p.offset_to_sweep_ms:+.1f} ms" if p.offset_to_sweep_ms is not None else "n/a"
        after = f"{p.pose_after_sweep_ms:+.1f} ms" if p.pose_after_sweep_ms is not None else "n/a"
        lines.append(f"  {p.parent} -> {p.child}  {p.rate_hz:.1f} Hz  to nearest sweep {offset}  "
                     f"written after the sweep {after}")
    lines.append(f"  static: {', '.join(f'{a} -> {b}' for a, b in report.static_frames) or 'none'}")
    lines += ["", "what the config does with it:"] + [f"  {f}" for f in report.findings]
    if report.problems:
        lines += ["", "problems:"] + [f"  {p}" for p in report.problems]
    return "\n".join(lines)
