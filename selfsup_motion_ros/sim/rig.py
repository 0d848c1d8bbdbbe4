"""The sensor rig of a SimConfig: the LiDAR caster, the camera renderers, calibrations, extrinsics and stamps."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from selfsup_motion_ros.core.types import CameraCalibration, NS_PER_S
from selfsup_motion_ros.sim.camera import Camera, calibration
from selfsup_motion_ros.sim.config import SimConfig
from selfsup_motion_ros.sim.lidar import Lidar
from selfsup_motion_ros.sim.realism import distortion_maps

LIDAR = "lidar"


@dataclass(frozen=True)
class SensorStamp:
    """One acquisition: ``sensor`` is LIDAR or a camera name; ``index`` counts that sensor's acquisitions;
    ``stamp_ns`` is absolute and ``t`` the scene time [s]."""

    stamp_ns: int
    t: float
    sensor: str
    index: int


class Rig:
    """Everything sensor-side of one SimConfig; nothing about the rig is hard-coded elsewhere."""

    def __init__(self, config: SimConfig) -> None:
        self.config = config
        self.T_base_lidar = config.lidar.mount.T_base_body()
        self.lidar = Lidar(config.lidar, self.T_base_lidar)
        self.cameras = {c.name: Camera(c, config.resolution, render_distance=config.render_distance)
                        for c in config.cameras}
        self.calibrations: dict[str, CameraCalibration] = {
            c.name: calibration(c, config.resolution, D=config.realism.distortion) for c in config.cameras}
        self.camera_index = {c.name: i for i, c in enumerate(config.cameras)}
        self._distortion_maps: dict[str, tuple[np.ndarray, np.ndarray]] = {}

    def __getstate__(self) -> dict:  # workers make their own maps (tens of MB) rather than receive them
        return {**self.__dict__, "_distortion_maps": {}}

    def distortion_maps(self, camera: str) -> tuple[np.ndarray, np.ndarray]:
        """``sim.realism.distortion_maps`` of a camera, made once."""
        if camera not in self._distortion_maps:
            cal = self.calibrations[camera]
            self._distortion_maps[camera] = distortion_maps(cal.K, cal.D, (cal.width, cal.height))
        return self._distortion_maps[camera]

    def extrinsics(self) -> dict[str, np.ndarray]:
        """Sensor frame -> (4, 4) T_base_sensor: the LiDAR frame and each camera's optical frame."""
        out = {self.config.lidar.frame_id: self.T_base_lidar.copy()}
        out.update({self.calibrations[name].frame_id: cam.T_base_cam.copy() for name, cam in self.cameras.items()})
        return out

    def schedule(self, duration_s: float) -> list[SensorStamp]:
        """Every acquisition in [0, duration_s) in stamp order (a sweep before a camera at an equal stamp).

        The LiDAR fires at k / rate; camera c at phase_c + j / camera_rate.
        """
        if not duration_s > 0:
            raise ValueError(f"scene duration must be > 0 s, got {duration_s!r}")
        start = self.config.start_stamp_ns
        items = []
        rate = self.config.lidar.rate_hz
        for k in range(math.ceil(duration_s * rate - 1e-9)):
            offset = round(k * NS_PER_S / rate)
            items.append(SensorStamp(start + offset, offset / NS_PER_S, LIDAR, k))
        for cam in self.config.cameras:
            n = math.ceil((duration_s - cam.phase) * self.config.camera_rate_hz - 1e-9)
            for j in range(max(n, 0)):
                offset = round((cam.phase + j / self.config.camera_rate_hz) * NS_PER_S)
                items.append(SensorStamp(start + offset, offset / NS_PER_S, cam.name, j))
        rank = {LIDAR: -1} | {c.name: i for i, c in enumerate(self.config.cameras)}
        return sorted(items, key=lambda s: (s.stamp_ns, rank[s.sensor]))
