"""nuScenes -> ROS 2 bags, one bag per scene, from the dataset's JSON tables (no nuscenes-devkit).

The devkit pins numpy < 2, so the tables are read directly, following its schema (schema.md of nuscenes-devkit):
``scene`` -> ``sample`` chain (``first_sample_token``, ``next``); per sensor channel a ``sample_data`` chain
(``prev``/``next``, ``is_key_frame``, ``filename`` under samples/ or sweeps/, ``fileformat``, ``timestamp`` in
microseconds) with its ``ego_pose`` and ``calibrated_sensor`` (-> ``sensor.channel``); ``sample_annotation`` boxes
(``translation``, ``rotation`` as w, x, y, z, ``size`` as width, length, height) of an ``instance`` (-> ``category``).

What a bag holds (topic names from ``TopicsConfig``; channel names lower-cased as camera names and frames, e.g.
``lidar_top``, ``cam_front`` in ``cam_front_optical_frame``):

- every LIDAR_TOP sample_data (20 Hz) as PointCloud2 (x y z intensity float32, ring uint16) from the .pcd.bin file
  (float32 x5: x, y, z, intensity, ring index);
- every camera sample_data (12 Hz) as CompressedImage with the original JPEG bytes (no re-encode), with CameraInfo
  (K from ``camera_intrinsic``, zero distortion: nuScenes images are undistorted) at the same stamp;
- map -> base_link on /tf at every converted sample_data's own ego pose and stamp;
- base_link -> sensor on /tf_static from ``calibrated_sensor`` (nuScenes' camera frames are optical frames already);
- keyframe boxes on the ground-truth topic, frame map, with instance tokens, category names, (length, width, height)
  and velocity from the neighbouring annotations (devkit's rule; NaN when unknown).

The same reader takes nuScenes-format data of another rig: the LiDAR channel is named by ``lidar_channel`` (default
LIDAR_TOP), and a camera channel is written when the topics config has a camera of its lower-cased name (the others,
and radar channels, are left out and listed in the report). Without the annotation tables (``sample_annotation``,
``instance``, ``category``) the bag has no ground truth, and the report says so. Timestamps may be integers or floats
(microseconds); they are rounded to integer nanoseconds. A missing or corrupt data file is skipped and counted, or
raises with ``strict``; the report goes to the bag's metadata.yaml
(``custom_data.nuscenes_conversion``) and to ``<scene>.conversion.json`` beside the bag, and is printed.
"""

from __future__ import annotations

import json
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from selfsup_motion_ros.core.geometry import se3_from_quat
from selfsup_motion_ros.core.topics import TopicsConfig
from selfsup_motion_ros.core.types import BoxSet, CameraCalibration, Sweep, TrackedBox
from selfsup_motion_ros.data.bag import BagWriter

TABLES = ("scene", "sample", "sample_data", "ego_pose", "calibrated_sensor", "sensor", "log")
ANNOTATION_TABLES = ("sample_annotation", "instance", "category")  # ground truth: optional
LIDAR_CHANNEL = "LIDAR_TOP"
US_TO_NS = 1000
PCD_COLUMNS = 5  # x, y, z, intensity, ring index
# The devkit's velocity rule: neighbours further apart than this (doubled when both exist) give an unknown velocity.
MAX_VELOCITY_GAP_S = 1.5
_JPEG_SOI = b"\xff\xd8\xff"
_JPEG_EOI = b"\xff\xd9"


class NuScenesError(ValueError):
    """The dataset directory or its tables are missing or inconsistent."""


def stamp_ns(record: dict) -> int:
    """A record's ``timestamp`` (microseconds, integer or float) in integer nanoseconds."""
    value = record["timestamp"]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
        raise NuScenesError(f"record {record.get('token')!r}: timestamp must be a finite number of microseconds, "
                            f"got {value!r}")
    if isinstance(value, int):
        return value * US_TO_NS
    # Whole and fractional microseconds apart: value * 1000 would round to 256 ns at today's epoch times (a float of
    # microseconds since 1970 itself resolves 0.25 us).
    whole = int(value)
    return whole * US_TO_NS + round((value - whole) * US_TO_NS)


def wxyz_to_xyzw(q: Sequence[float]) -> np.ndarray:
    """A nuScenes quaternion (w, x, y, z) in the project's order (x, y, z, w)."""
    w, x, y, z = (float(v) for v in q)
    return np.array([x, y, z, w])


def pose_to_se3(record: dict) -> np.ndarray:
    """(4, 4) transform of a nuScenes record with ``translation`` [m] and ``rotation`` (w, x, y, z)."""
    return se3_from_quat(wxyz_to_xyzw(record["rotation"]), np.asarray(record["translation"], dtype=np.float64))


class NuScenesTables:
    """The JSON tables of one nuScenes version, indexed by token.

    Args:
        dataroot: the dataset root (holding ``samples/``, ``sweeps/`` and ``<version>/``).
        version: e.g. ``v1.0-mini``.

    Raises:
        NuScenesError: if the directory or a table is missing or not a JSON list of records with tokens.
    """

    def __init__(self, dataroot: str | Path, version: str) -> None:
        self.dataroot = Path(dataroot)
        self.version = version
        if not self.dataroot.is_dir():
            raise NuScenesError(f"nuScenes dataroot {self.dataroot} is not a directory")
        table_dir = self.dataroot / version
        if not table_dir.is_dir():
            found = sorted(p.name for p in self.dataroot.iterdir() if p.is_dir())
            raise NuScenesError(f"no table directory {table_dir} for version {version!r}; dataroot holds {found}")
        self._rows = {name: self._load(table_dir / f"{name}.json") for name in TABLES}
        present = [name for name in ANNOTATION_TABLES if (table_dir / f"{name}.json").is_file()]
        if present and len(present) < len(ANNOTATION_TABLES):
            raise NuScenesError(f"{table_dir} has the annotation table(s) {present} but not all of "
                                f"{list(ANNOTATION_TABLES)}: give all of them (ground truth) or none")
        self.has_annotations = bool(present)
        self._rows.update({name: self._load(table_dir / f"{name}.json") if present else [] for name in ANNOTATION_TABLES})
        self._by_token = {name: {r["token"]: r for r in rows} for name, rows in self._rows.items()}
        # Reverse indexes (as the devkit builds them): a sample's annotations and its keyframe sample_data.
        self.annotations_of_sample: dict[str, list[dict]] = defaultdict(list)
        for ann in self._rows["sample_annotation"]:
            self.annotations_of_sample[ann["sample_token"]].append(ann)
        self.keyframes_of_sample: dict[str, list[dict]] = defaultdict(list)
        for sd in self._rows["sample_data"]:
            if sd["is_key_frame"]:
                self.keyframes_of_sample[sd["sample_token"]].append(sd)

    @staticmethod
    def _load(path: Path) -> list[dict]:
        if not path.is_file():
            raise NuScenesError(f"nuScenes table {path} is missing")
        try:
            rows = json.loads(path.read_text())
        except json.JSONDecodeError as err:
            raise NuScenesError(f"nuScenes table {path} is not valid JSON: {err}") from err
        if not isinstance(rows, list) or not all(isinstance(r, dict) and "token" in r for r in rows):
            raise NuScenesError(f"nuScenes table {path} must be a JSON list of records with a 'token'")
        return rows

    def rows(self, table: str) -> list[dict]:
        """Every record of ``table``."""
        return self._rows[table]

    def get(self, table: str, token: str) -> dict:
        """The record of ``table`` with ``token``.

        Raises:
            NuScenesError: if there is none (a dangling foreign key).
        """
        try:
            return self._by_token[table][token]
        except KeyError:
            raise NuScenesError(f"nuScenes table {table!r} has no record with token {token!r}") from None

    def scene_by_name(self, name: str) -> dict:
        """The scene record named ``name`` (e.g. ``scene-0061``).

        Raises:
            NuScenesError: if there is none, listing the scenes there are.
        """
        for scene in self._rows["scene"]:
            if scene["name"] == name:
                return scene
        names = sorted(s["name"] for s in self._rows["scene"])
        raise NuScenesError(f"no scene {name!r} in {self.version}; scenes: {names}")

    def channel(self, sample_data: dict) -> str:
        """Sensor channel (e.g. ``CAM_FRONT``) of a sample_data record."""
        calib = self.get("calibrated_sensor", sample_data["calibrated_sensor_token"])
        return self.get("sensor", calib["sensor_token"])["channel"]

    def modality(self, channel: str) -> str:
        """Modality (``camera``, ``lidar`` or ``radar``) of a sensor channel."""
        return next(s["modality"] for s in self._rows["sensor"] if s["channel"] == channel)


def scene_samples(tables: NuScenesTables, scene: dict) -> list[dict]:
    """The scene's samples (keyframes) in order, following ``first_sample_token`` and ``next``.

    Raises:
        NuScenesError: if the chain's length differs from ``nbr_samples`` or it loops.
    """
    samples, token, seen = [], scene["first_sample_token"], set()
    while token:
        if token in seen:
            raise NuScenesError(f"scene {scene['name']}: sample chain loops at {token!r}")
        seen.add(token)
        sample = tables.get("sample", token)
        samples.append(sample)
        token = sample["next"]
    if len(samples) != scene["nbr_samples"]:
        raise NuScenesError(f"scene {scene['name']}: sample chain has {len(samples)} samples, nbr_samples says "
                            f"{scene['nbr_samples']}")
    return samples


def channel_chains(tables: NuScenesTables, samples: list[dict]) -> dict[str, list[dict]]:
    """Channel -> every sample_data of the scene on that channel in time order (keyframes and sweeps).

    Each chain starts from the channel's keyframe of the first sample and follows ``prev`` to the scene's start and
    ``next`` to its end.
    """
    chains = {}
    for sd in tables.keyframes_of_sample.get(samples[0]["token"], []):
        channel = tables.channel(sd)
        head = sd
        while head["prev"]:
            head = tables.get("sample_data", head["prev"])
        chain, token, seen = [], head["token"], set()
        while token:
            if token in seen:
                raise NuScenesError(f"sample_data chain of {channel} loops at {token!r}")
            seen.add(token)
            record = tables.get("sample_data", token)
            chain.append(record)
            token = record["next"]
        chains[channel] = chain
    return chains


def box_velocity(tables: NuScenesTables, ann: dict) -> np.ndarray:
    """(3,) velocity [m/s] of an annotation from its neighbours (central difference when both exist, else with the
    one there is); NaN if it has none or they are too far apart in time (devkit's rule)."""
    has_prev, has_next = bool(ann["prev"]), bool(ann["next"])
    if not (has_prev or has_next):
        return np.full(3, np.nan)
    first = tables.get("sample_annotation", ann["prev"]) if has_prev else ann
    last = tables.get("sample_annotation", ann["next"]) if has_next else ann
    dt = (stamp_ns(tables.get("sample", last["sample_token"])) - stamp_ns(tables.get("sample", first["sample_token"])))
    dt *= 1e-9
    max_gap = MAX_VELOCITY_GAP_S * (2 if has_prev and has_next else 1)
    if dt <= 0 or dt > max_gap:
        return np.full(3, np.nan)
    return (np.asarray(last["translation"], dtype=np.float64) - np.asarray(first["translation"])) / dt


def sample_boxes(tables: NuScenesTables, sample: dict, *, map_frame: str) -> BoxSet:
    """The sample's annotations as a BoxSet in the map frame; size (w, l, h) -> (length, width, height)."""
    boxes = []
    for ann in tables.annotations_of_sample.get(sample["token"], []):
        instance = tables.get("instance", ann["instance_token"])
        width, length, height = (float(v) for v in ann["size"])
        boxes.append(TrackedBox(instance_id=ann["instance_token"],
                                category=tables.get("category", instance["category_token"])["name"],
                                T_frame_box=pose_to_se3(ann), size=np.array([length, width, height]),
                                velocity=box_velocity(tables, ann)))
    return BoxSet(stamp_ns=stamp_ns(sample), frame_id=map_frame, boxes=boxes)


def read_lidar(path: Path, *, stamp_ns: int, frame_id: str) -> Sweep:
    """A .pcd.bin file (float32 x5: x, y, z, intensity, ring) as a Sweep; points (N, 4) float32.

    Raises:
        ValueError: if the file size is not a multiple of 20 bytes or values are not finite / ring not integral.
    """
    raw = path.read_bytes()
    row = PCD_COLUMNS * 4
    if len(raw) % row:
        raise ValueError(f"LiDAR file {path} has {len(raw)} bytes, not a multiple of {row} (float32 x5 per point)")
    data = np.frombuffer(raw, dtype="<f4").reshape(-1, PCD_COLUMNS)
    if not np.isfinite(data).all():
        raise ValueError(f"LiDAR file {path} holds non-finite values")
    ring = data[:, 4]
    if np.any(ring < 0) or np.any(ring > np.iinfo(np.uint16).max) or np.any(ring != np.round(ring)):
        raise ValueError(f"LiDAR file {path}: ring column is not a uint16 index (range {ring.min()}..{ring.max()})")
    return Sweep(stamp_ns=stamp_ns, frame_id=frame_id, points=np.ascontiguousarray(data[:, :4]),
                 ring=ring.astype(np.uint16))


def read_jpeg(path: Path) -> bytes:
    """The bytes of a JPEG file, checked for the start and end markers (catches truncated files).

    Raises:
        ValueError: if the file is not a complete JPEG.
    """
    data = path.read_bytes()
    if not data.startswith(_JPEG_SOI) or not data.rstrip(b"\x00").endswith(_JPEG_EOI):
        raise ValueError(f"image file {path} is not a complete JPEG ({len(data)} bytes, starts {data[:4]!r})")
    return data


@dataclass
class ConversionReport:
    """What one scene's conversion wrote and skipped."""

    scene: str
    bag: str
    version: str
    counts: dict[str, int] = field(default_factory=dict)
    skipped: list[dict[str, str]] = field(default_factory=list)
    channels_left_out: list[str] = field(default_factory=list)
    log: dict[str, str] = field(default_factory=dict)
    ground_truth: bool = True

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=2, sort_keys=True)

    def summary(self) -> str:
        """One paragraph for the console."""
        counts = ", ".join(f"{t} {n}" for t, n in sorted(self.counts.items()))
        text = f"{self.scene} -> {self.bag}: {counts}"
        if self.channels_left_out:
            text += f"\n  left out (not in the topic contract): {', '.join(self.channels_left_out)}"
        if not self.ground_truth:
            text += "\n  no annotation tables: no ground truth (eval needs it; labelling and training do not)"
        if self.skipped:
            text += f"\n  SKIPPED {len(self.skipped)} file(s):"
            text += "".join(f"\n    {s['file']}: {s['reason']}" for s in self.skipped)
        return text


def _calibration(tables: NuScenesTables, sd: dict, camera: str) -> CameraCalibration:
    calib = tables.get("calibrated_sensor", sd["calibrated_sensor_token"])
    K = np.asarray(calib["camera_intrinsic"], dtype=np.float64)
    if K.shape != (3, 3):
        raise NuScenesError(f"calibrated_sensor {calib['token']} of {camera}: camera_intrinsic must be 3x3, "
                            f"got {calib['camera_intrinsic']}")
    return CameraCalibration(camera=camera, frame_id=sensor_frame(camera, lidar=False), width=int(sd["width"]),
                             height=int(sd["height"]), K=K,
                             D=np.zeros(5), distortion_model="plumb_bob")


def sensor_frame(channel: str, *, lidar: bool) -> str:
    """The frame of a channel: ``lidar_top``; a camera's is its optical frame (nuScenes' camera frames are optical
    frames: x right, y down, z along the view), named as ROS names them, ``cam_front_optical_frame``."""
    return channel.lower() if lidar else f"{channel.lower()}_optical_frame"


def _extrinsics(tables: NuScenesTables, chains: dict[str, list[dict]], lidar_channel: str) -> dict[str, np.ndarray]:
    """Frame -> T_base_sensor, one per channel; a channel whose calibration changes within the scene is an error."""
    extrinsics = {}
    for channel, chain in chains.items():
        tokens = {sd["calibrated_sensor_token"] for sd in chain}
        if len(tokens) != 1:
            raise NuScenesError(f"channel {channel} has {len(tokens)} calibrations within one scene; /tf_static "
                                f"holds one: {sorted(tokens)}")
        calibrated = tables.get("calibrated_sensor", tokens.pop())
        extrinsics[sensor_frame(channel, lidar=channel == lidar_channel)] = pose_to_se3(calibrated)
    return extrinsics


def _events(chains: dict[str, list[dict]], samples: list[dict]) -> list[tuple[int, int, str, dict]]:
    """(stamp [ns], order, kind, record) of everything to write, in time order; boxes after the sweep they label."""
    events = [(stamp_ns(sd), 0, channel, sd) for channel, chain in chains.items() for sd in chain]
    events += [(stamp_ns(s), 1, "boxes", s) for s in samples]
    events.sort(key=lambda e: (e[0], e[1]))
    return events


def convert_scene(tables: NuScenesTables, scene_name: str, out_dir: str | Path, *, storage: str = "mcap",
                  strict: bool = False, topics: TopicsConfig | None = None, lidar_channel: str = LIDAR_CHANNEL,
                  progress: bool = True) -> ConversionReport:
    """Write one scene as a bag ``out_dir/<scene_name>`` and its report ``out_dir/<scene_name>.conversion.json``.

    Args:
        tables: the loaded tables; scene_name: e.g. ``scene-0061``; out_dir: created if missing.
        storage: ``mcap`` or ``sqlite3``.
        strict: raise on the first missing or corrupt data file instead of skipping and counting it.
        topics: topic names (default ``TopicsConfig()``); a camera channel is written when a configured camera has
            its lower-cased name.
        lidar_channel: the channel of the LiDAR sweeps (nuScenes: LIDAR_TOP).
        progress: show a tqdm bar over the scene's messages.

    Raises:
        NuScenesError: unknown scene or inconsistent tables. ValueError / FileNotFoundError: a bad data file
        with ``strict``, or an existing bag path.
    """
    topics = topics or TopicsConfig()
    scene = tables.scene_by_name(scene_name)
    samples = scene_samples(tables, scene)
    chains = channel_chains(tables, samples)
    cameras, found = {c.name for c in topics.cameras}, sorted(chains)
    left_out = sorted(c for c in chains if c != lidar_channel
                      and (tables.modality(c) != "camera" or c.lower() not in cameras))
    chains = {c: chain for c, chain in chains.items() if c not in left_out}
    if lidar_channel not in chains:
        raise NuScenesError(f"scene {scene_name} has no {lidar_channel} data; its channels: {found} "
                            f"(--lidar-channel names another)")
    log = tables.get("log", scene["log_token"])
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    report = ConversionReport(scene=scene_name, bag=str(out_dir / scene_name), version=tables.version,
                              channels_left_out=left_out, ground_truth=tables.has_annotations,
                              log={k: str(log.get(k, "")) for k in ("logfile", "vehicle", "date_captured", "location")})
    events = _events(chains, samples)
    with BagWriter(out_dir / scene_name, topics=topics, storage=storage) as bag:
        bag.write_static_transforms(_extrinsics(tables, chains, lidar_channel), stamp_ns=events[0][0])
        for stamp, _, kind, record in tqdm(events, desc=scene_name, unit="record", disable=not progress):
            if kind == "boxes":
                if not tables.has_annotations:
                    continue
                bag.write_boxes(sample_boxes(tables, record, map_frame=topics.map_frame))
            else:
                _write_sample_data(bag, tables, kind, record, stamp, report, strict=strict,
                                   lidar=kind == lidar_channel)
        report.counts = dict(bag.counts)
        bag.set_custom_data("nuscenes_conversion", report.to_json())
    (out_dir / f"{scene_name}.conversion.json").write_text(report.to_json())
    return report


def _write_sample_data(bag: BagWriter, tables: NuScenesTables, channel: str, sd: dict, stamp: int,
                       report: ConversionReport, *, strict: bool, lidar: bool) -> None:
    """One sensor message and the ego pose at its stamp; a missing or corrupt file is skipped (or raised)."""
    path = tables.dataroot / sd["filename"]
    camera = channel.lower()  # the configured camera of this channel
    expected_format = "pcd" if lidar else "jpg"
    try:
        if sd["fileformat"] != expected_format:
            raise ValueError(f"sample_data {sd['token']} of {channel} has fileformat {sd['fileformat']!r}, "
                             f"expected {expected_format!r}")
        if lidar:
            payload: Any = read_lidar(path, stamp_ns=stamp, frame_id=sensor_frame(channel, lidar=True))
        else:
            payload = read_jpeg(path)
    except (OSError, ValueError) as err:
        if strict:
            raise
        report.skipped.append({"file": sd["filename"], "reason": f"{type(err).__name__}: {err}"})
        return
    bag.write_ego_pose(stamp_ns=stamp, T_map_base=pose_to_se3(tables.get("ego_pose", sd["ego_pose_token"])))
    if lidar:
        bag.write_sweep(payload)
        return
    bag.write_jpeg(stamp_ns=stamp, camera=camera, frame_id=sensor_frame(channel, lidar=False), data=payload)
    bag.write_camera_info(stamp_ns=stamp, calibration=_calibration(tables, sd, camera))


def convert_nuscenes(dataroot: str | Path, version: str, out_dir: str | Path, *, scenes: Sequence[str] = (),
                     storage: str = "mcap", strict: bool = False, topics: TopicsConfig | None = None,
                     lidar_channel: str = LIDAR_CHANNEL, progress: bool = True) -> list[ConversionReport]:
    """Convert the named scenes (default: every scene of the version), one bag each; see ``convert_scene``."""
    tables = NuScenesTables(dataroot, version)
    names = list(scenes) or [s["name"] for s in tables.rows("scene")]
    for name in names:
        tables.scene_by_name(name)  # fail on a typo before writing anything
    if existing := [str(Path(out_dir) / n) for n in names if (Path(out_dir) / n).exists()]:
        raise ValueError(f"bag path(s) already exist, remove them or choose another --out: {existing}")
    return [convert_scene(tables, name, out_dir, storage=storage, strict=strict, topics=topics,
                          lidar_channel=lidar_channel, progress=progress) for name in names]
