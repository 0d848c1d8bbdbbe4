"""Configuration of the synthetic nuScenes-like world (YAML section ``sim``).

The rig follows nuScenes' vehicle: a 32-beam LiDAR (HDL-32E) on the roof at about 1.84 m, six cameras around it.
Mounts are poses of the sensor body in ``base_link`` (x forward, y left, z up; rear axle at ground height); a camera's
optical frame (z forward, x right, y down) is derived from its body mount. Angles are radians, lengths metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from selfsup_motion_ros.core.geometry import se3

# Optical frame axes (x right, y down, z forward) expressed in a body frame with x forward, y left, z up.
_R_BODY_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def _require(condition: bool, message: str) -> None:
    if not condition:
        raise ValueError(message)


def rpy_to_rotation(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """(3, 3) rotation Rz(yaw) @ Ry(pitch) @ Rx(roll), angles in radians."""
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(yaw), math.sin(yaw))
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return rz @ ry @ rx


@dataclass(frozen=True)
class Mount:
    """Pose of a sensor body in ``base_link``: translation (x, y, z) [m] and roll, pitch, yaw [rad]."""

    translation: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def T_base_body(self) -> np.ndarray:
        """(4, 4) transform from the sensor body frame to ``base_link``."""
        return se3(rpy_to_rotation(*self.rpy), np.asarray(self.translation, dtype=np.float64))


@dataclass(frozen=True)
class LidarConfig:
    """The spinning LiDAR (nuScenes' HDL-32E).

    The rolling azimuth is not modelled: every ray of a sweep is cast at the sweep stamp from one sensor pose.

    Attributes:
        frame_id: frame of the points (``lidar_top``).
        mount: pose in base_link; nuScenes' LiDAR has x to the vehicle's right, y forward (yaw -90 deg).
        rate_hz: sweeps per second.
        beams: number of beams, evenly spaced from ``elevation_min`` to ``elevation_max`` [rad].
        azimuth_steps: rays per beam and revolution.
        min_range, max_range: returns outside [min, max] metres are dropped.
        range_noise: standard deviation of the range noise [m].
        dropout: probability that a return is lost.
    """

    frame_id: str = "lidar_top"
    mount: Mount = field(default_factory=lambda: Mount((0.943713, 0.0, 1.84023), (0.0, 0.0, -math.pi / 2)))
    rate_hz: float = 20.0
    beams: int = 32
    elevation_min: float = math.radians(-30.67)
    elevation_max: float = math.radians(10.67)
    azimuth_steps: int = 1085
    min_range: float = 0.3
    max_range: float = 80.0
    range_noise: float = 0.02
    dropout: float = 0.03

    def __post_init__(self) -> None:
        _require(self.rate_hz > 0, f"sim.lidar.rate_hz must be > 0, got {self.rate_hz!r}")
        _require(self.beams >= 2, f"sim.lidar.beams must be >= 2, got {self.beams!r}")
        _require(self.azimuth_steps >= 8, f"sim.lidar.azimuth_steps must be >= 8, got {self.azimuth_steps!r}")
        _require(-math.pi / 2 < self.elevation_min < self.elevation_max < math.pi / 2,
                 f"sim.lidar elevations must satisfy -pi/2 < min < max < pi/2, got "
                 f"{(self.elevation_min, self.elevation_max)}")
        _require(0 <= self.min_range < self.max_range,
                 f"sim.lidar ranges must satisfy 0 <= min < max, got {(self.min_range, self.max_range)}")
        _require(self.range_noise >= 0, f"sim.lidar.range_noise must be >= 0, got {self.range_noise!r}")
        _require(0 <= self.dropout < 1, f"sim.lidar.dropout must be in [0, 1), got {self.dropout!r}")

    def elevations(self) -> np.ndarray:
        """(beams,) beam elevation angles [rad], ascending; the ring index of a point is its beam's index here."""
        return np.linspace(self.elevation_min, self.elevation_max, self.beams)


@dataclass(frozen=True)
class CameraConfig:
    """One camera: body mount in base_link (x along the viewing direction), horizontal field of view [rad] and the
    phase [s] of its first frame after the scene start, so that its stamps fall between LiDAR stamps. Its images and
    CameraInfo are in ``frame_id``, the camera's optical frame (x right, y down, z along the view; "" =
    ``<name>_optical_frame``, the ROS convention)."""

    name: str
    mount: Mount
    fov: float = math.radians(70.0)
    phase: float = 0.0
    frame_id: str = ""

    def __post_init__(self) -> None:
        if not self.frame_id:
            object.__setattr__(self, "frame_id", f"{self.name}_optical_frame")
        _require(0 < self.fov < math.radians(170.0),
                 f"sim camera {self.name}: fov must be in (0, 170 deg) in radians, got {self.fov!r}")
        _require(self.phase >= 0, f"sim camera {self.name}: phase must be >= 0 s, got {self.phase!r}")

    def T_base_optical(self) -> np.ndarray:
        """(4, 4) transform from the camera optical frame (z forward, x right, y down) to ``base_link``."""
        T = self.mount.T_base_body()
        T[:3, :3] = T[:3, :3] @ _R_BODY_OPTICAL
        return T


# nuScenes-like mounts (x, y, z [m]), viewing yaw [deg] and horizontal fov [deg] of the six cameras, in the order
# of core.topics.CAMERAS_NUSCENES.
_CAMERA_MOUNTS = {
    "cam_front": ((1.70, 0.016, 1.51), 0.0, 70.0),
    "cam_front_left": ((1.52, 0.495, 1.51), 55.0, 70.0),
    "cam_front_right": ((1.55, -0.493, 1.50), -55.0, 70.0),
    "cam_back": ((0.03, 0.003, 1.58), 180.0, 110.0),
    "cam_back_left": ((1.04, 0.485, 1.59), 110.0, 70.0),
    "cam_back_right": ((1.01, -0.481, 1.56), -110.0, 70.0),
}


def _nuscenes_cameras() -> tuple[CameraConfig, ...]:
    # Phases 8.5 ms apart from 4 ms: 12 Hz and 20 Hz stamps meet only at multiples of 1/60 s, and every phase stays
    # >= 3.5 ms away from those, so no camera frame is within 3.5 ms of a sweep.
    cams = []
    for i, (name, (xyz, yaw_deg, fov_deg)) in enumerate(_CAMERA_MOUNTS.items()):
        cams.append(CameraConfig(name=name, mount=Mount(xyz, (0.0, 0.0, math.radians(yaw_deg))),
                                 fov=math.radians(fov_deg), phase=round(0.004 + 0.0085 * i, 4)))
    return tuple(cams)


@dataclass(frozen=True)
class EgoConfig:
    """The ego vehicle (nuScenes' Renault Zoe): box in base_link, speed profile.

    Attributes:
        size: length, width, height [m] of the body box up to the bonnet line (what the roof LiDAR sees of the
            ego, nuScenes' ego-point region); box_offset_x: box centre ahead of base_link (rear axle) [m].
        max_speed: cruise speeds are drawn from [cruise_min, max_speed] m/s.
        accel, decel: magnitudes [m/s^2]; stop_rate: stops per 10 s of driving (stop-and-go).
        stop_duration: (min, max) seconds standing at a stop.
        lane: index of the lane the ego drives in (0 = next to the centre line).
        turn_probability: chance of turning at each intersection.
    """

    size: tuple[float, float, float] = (4.08, 1.73, 1.1)
    box_offset_x: float = 1.34
    cruise_min: float = 7.0
    max_speed: float = 15.0
    accel: float = 1.8
    decel: float = 2.5
    stop_rate: float = 0.6
    stop_duration: tuple[float, float] = (1.5, 3.5)
    lane: int = 0
    turn_probability: float = 0.4

    def __post_init__(self) -> None:
        _require(0 < self.cruise_min <= self.max_speed,
                 f"sim.ego speeds must satisfy 0 < cruise_min <= max_speed, got {(self.cruise_min, self.max_speed)}")
        _require(self.accel > 0 and self.decel > 0, f"sim.ego accel/decel must be > 0, got {(self.accel, self.decel)}")
        _require(self.stop_rate >= 0, f"sim.ego.stop_rate must be >= 0, got {self.stop_rate!r}")
        _require(0 <= self.turn_probability <= 1,
                 f"sim.ego.turn_probability must be in [0, 1], got {self.turn_probability!r}")


ACTOR_KINDS = ("car", "truck", "bus", "cyclist", "pedestrian")


@dataclass(frozen=True)
class WorldConfig:
    """Layout of the road lattice and how densely it is populated.

    Roads run along x = i * block_size and y = j * block_size; from a road's centre line outwards: lanes of
    ``lane_width`` (``lanes`` per direction), a bike lane, a parking strip, the sidewalk, then the buildings.
    Actor counts are per 10 s of scene and are placed near the ego's route, so every scene stays dense.

    Attributes:
        block_size: spacing of the road lattice [m].
        lane_width, lanes: lane width [m] and lanes per direction.
        bike_lane, parking, sidewalk: widths [m] of the strips beyond the lanes.
        cars, trucks, cyclists, pedestrians: moving actors per 10 s (some stand still or stop).
        parked_fill: fraction of parking strip length filled with parked cars.
        pole_spacing: street pole spacing along sidewalks [m]; clutter_per_100m: cones, barriers, racks.
        terrain_amplitude, terrain_wavelength: gentle slope of the ground (sinusoidal) [m].
        bump_amplitude, bump_wavelength: small ground unevenness [m].
        spawn_radius: actors are placed this close [m] to where the ego is at their spawn time.
        car_speed, truck_speed, bus_speed, cyclist_speed, pedestrian_speed: (min, max) cruise speed [m/s] of each
            kind; an actor cruises, speeds up, stops, stops and goes again or stands (a traffic mix's preset sets
            them: config/presets/urban-slow.yaml, highway.yaml).
    """

    block_size: float = 90.0
    lane_width: float = 3.5
    lanes: int = 2
    bike_lane: float = 1.6
    parking: float = 2.4
    sidewalk: float = 4.5
    cars: int = 22
    trucks: int = 5
    cyclists: int = 8
    pedestrians: int = 30
    parked_fill: float = 0.6
    pole_spacing: float = 18.0
    clutter_per_100m: float = 6.0
    terrain_amplitude: float = 0.6
    terrain_wavelength: float = 220.0
    bump_amplitude: float = 0.03
    bump_wavelength: float = 4.0
    spawn_radius: float = 40.0
    car_speed: tuple[float, float] = (6.0, 20.0)
    truck_speed: tuple[float, float] = (5.0, 13.0)
    bus_speed: tuple[float, float] = (5.0, 11.0)
    cyclist_speed: tuple[float, float] = (2.5, 6.5)
    pedestrian_speed: tuple[float, float] = (0.8, 1.8)

    def __post_init__(self) -> None:
        for name in ACTOR_KINDS:
            lo, hi = speeds = tuple(float(v) for v in getattr(self, f"{name}_speed"))
            _require(0 < lo <= hi, f"sim.world.{name}_speed must be (min, max) with 0 < min <= max [m/s], got "
                                   f"{getattr(self, f'{name}_speed')!r}")
            object.__setattr__(self, f"{name}_speed", speeds)
        for name in ("block_size", "lane_width", "bike_lane", "parking", "sidewalk", "terrain_wavelength",
                     "bump_wavelength", "spawn_radius", "pole_spacing"):
            _require(getattr(self, name) > 0, f"sim.world.{name} must be > 0, got {getattr(self, name)!r}")
        _require(self.lanes >= 1, f"sim.world.lanes must be >= 1, got {self.lanes!r}")
        for name in ("cars", "trucks", "cyclists", "pedestrians"):
            _require(getattr(self, name) >= 0, f"sim.world.{name} must be >= 0, got {getattr(self, name)!r}")
        _require(0 <= self.parked_fill <= 1, f"sim.world.parked_fill must be in [0, 1], got {self.parked_fill!r}")
        _require(self.block_size > 2 * (self.road_half_width + self.sidewalk) + 20,
                 f"sim.world.block_size {self.block_size} m leaves no room for buildings between the roads")

    @property
    def road_half_width(self) -> float:
        """Distance from a road's centre line to the curb [m]."""
        return self.lanes * self.lane_width + self.bike_lane + self.parking


@dataclass(frozen=True)
class RealismConfig:
    """What real rigs add to clean sensor data (all off by default; ``config/presets/realism.yaml`` turns them on).

    Attributes:
        camera_stamp_offset: each image is stamped this much after its exposure [s] (a driver that stamps on
            arrival); the CameraInfo stamps follow.
        camera_stamp_jitter: standard deviation of a per-image random addition to that offset [s].
        rolling_shutter: readout time from the top row to the bottom one [s]; the stamp is the middle row's
            exposure. Rendered in ``rolling_shutter_bands`` horizontal bands, each at its own time.
        rolling_shutter_bands: bands of a rolling-shutter image (at most one per row; more: closer to per-row
            exposure; each band renders only its rows, so a band costs a few ms of set-up).
        distortion: plumb_bob (k1, k2, p1, p2, k3) lens distortion applied to every image and written to its
            CameraInfo D (K unchanged), as a driver publishing raw images does.
        exposure_jitter: standard deviation of a per-image brightness gain around 1 (auto exposure).
        pose_noise_m / pose_noise_deg: standard deviation of independent noise on each /tf ego pose's position
            (x, y) and heading (localisation error); ground-truth boxes stay exact.
    """

    camera_stamp_offset: float = 0.0
    camera_stamp_jitter: float = 0.0
    rolling_shutter: float = 0.0
    rolling_shutter_bands: int = 8
    distortion: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)
    exposure_jitter: float = 0.0
    pose_noise_m: float = 0.0
    pose_noise_deg: float = 0.0

    def __post_init__(self) -> None:
        for name in ("camera_stamp_jitter", "rolling_shutter", "exposure_jitter", "pose_noise_m", "pose_noise_deg"):
            _require(getattr(self, name) >= 0, f"sim.realism.{name} must be >= 0, got {getattr(self, name)!r}")
        _require(abs(self.camera_stamp_offset) < 1.0,
                 f"sim.realism.camera_stamp_offset must be within +-1 s, got {self.camera_stamp_offset!r}")
        _require(self.rolling_shutter_bands >= 1,
                 f"sim.realism.rolling_shutter_bands must be >= 1, got {self.rolling_shutter_bands!r}")
        _require(len(self.distortion) == 5, f"sim.realism.distortion takes (k1, k2, p1, p2, k3), got "
                                            f"{self.distortion!r}")

    @property
    def distorted(self) -> bool:
        return any(self.distortion)


@dataclass(frozen=True)
class SimConfig:
    """The simulated scene: world, ego, LiDAR, cameras, image size and stamps.

    Attributes:
        resolution: camera image (width, height) in pixels; K follows from it and each camera's fov.
        camera_rate_hz: frames per second of every camera.
        start_stamp_ns: stamp of the scene start (integer nanoseconds).
        render_distance: cameras draw objects up to this far [m]; the ground is drawn to the horizon.
        jpeg_quality: quality of the JPEG images written to bags.
        realism: stamp offsets, rolling shutter, lens distortion, exposure and pose noise (off by default).
    """

    world: WorldConfig = field(default_factory=WorldConfig)
    ego: EgoConfig = field(default_factory=EgoConfig)
    lidar: LidarConfig = field(default_factory=LidarConfig)
    cameras: tuple[CameraConfig, ...] = field(default_factory=_nuscenes_cameras)
    resolution: tuple[int, int] = (800, 450)
    camera_rate_hz: float = 12.0
    start_stamp_ns: int = 1_700_000_000_000_000_000
    render_distance: float = 150.0
    jpeg_quality: int = 90
    realism: RealismConfig = field(default_factory=RealismConfig)

    def __post_init__(self) -> None:
        w, h = self.resolution
        _require(w >= 16 and h >= 16, f"sim.resolution must be (width, height) >= 16 px, got {self.resolution!r}")
        _require(self.camera_rate_hz > 0, f"sim.camera_rate_hz must be > 0, got {self.camera_rate_hz!r}")
        _require(self.start_stamp_ns >= 0, f"sim.start_stamp_ns must be >= 0, got {self.start_stamp_ns!r}")
        _require(self.render_distance > 0, f"sim.render_distance must be > 0, got {self.render_distance!r}")
        _require(1 <= self.jpeg_quality <= 100, f"sim.jpeg_quality must be in [1, 100], got {self.jpeg_quality!r}")
        names = [c.name for c in self.cameras]
        _require(len(set(names)) == len(names), f"sim.cameras has duplicate names: {names}")


def parse_resolution(text: str) -> tuple[int, int]:
    """``"800x450"`` -> (800, 450); ValueError naming the text otherwise."""
    parts = text.lower().split("x")
    if len(parts) != 2 or not all(p.isdigit() for p in parts):
        raise ValueError(f"resolution must look like WIDTHxHEIGHT (e.g. 800x450), got {text!r}")
    return int(parts[0]), int(parts[1])
