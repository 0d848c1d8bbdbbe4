"""Typed configuration loaded from YAML: one ``Config`` with a section per stage.

Every section is a dataclass; unknown keys and wrong types are rejected with the offending key path, so that a typo in
config/*.yaml is an error, not a silently ignored setting.
"""

from __future__ import annotations

import dataclasses
import re
import types
import typing
from dataclasses import dataclass, field
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

import yaml

from selfsup_motion_ros.core.bev import GridConfig
from selfsup_motion_ros.core.checks import require
from selfsup_motion_ros.labels.config import LabelsConfig
from selfsup_motion_ros.model.config import LossConfig, ModelConfig
from selfsup_motion_ros.sim.config import SimConfig
from selfsup_motion_ros.training.config import TrainConfig
from selfsup_motion_ros.training.promotion import PromotionConfig
from selfsup_motion_ros.training.replay_buffer import ReplayConfig

PRESETS_DIR = Path("config") / "presets"
CAMERAS_NUSCENES = (
    "cam_front", "cam_front_left", "cam_front_right", "cam_back", "cam_back_left", "cam_back_right",
)


@dataclass(frozen=True)
class CameraTopics:
    """Topics of one camera; ``image_transport`` is ``compressed`` (sensor_msgs/CompressedImage) or ``raw``."""

    name: str
    image_topic: str
    info_topic: str
    image_transport: str = "compressed"

    def __post_init__(self) -> None:
        if self.image_transport not in ("compressed", "raw"):
            raise ValueError(f"camera {self.name}: image_transport must be 'compressed' or 'raw', "
                             f"got {self.image_transport!r}")


def _nuscenes_cameras() -> tuple[CameraTopics, ...]:
    return tuple(CameraTopics(name=c, image_topic=f"{c}/image_rect_compressed", info_topic=f"{c}/camera_info")
                 for c in CAMERAS_NUSCENES)


def root_topic(name: str) -> str:
    """``name`` resolved in the root namespace, as a bag records it: ``lidar_top`` -> ``/lidar_top``."""
    return name if name.startswith("/") else f"/{name}"


_TOPIC_NAME = re.compile(r"^/?[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*$")


@dataclass(frozen=True)
class TopicsConfig:
    """The topic contract (design.md); every name can be changed for another vehicle stack.

    Names are relative by default, so the nodes resolve them in their namespace (``-r __ns:=/car1`` moves the whole
    system to ``/car1/lidar_top``, ...); a name with a leading ``/`` stays absolute. Bags record names as resolved in
    the root namespace, and the offline tools read and write them so (``in_root``).
    """

    lidar: str = "lidar_top"
    cameras: tuple[CameraTopics, ...] = field(default_factory=_nuscenes_cameras)
    tf: str = "tf"
    tf_static: str = "tf_static"
    odom: str = "odom"
    clock: str = "clock"
    ground_truth: str = "ground_truth/objects"
    map_frame: str = "map"
    base_frame: str = "base_link"

    def __post_init__(self) -> None:
        names = {"lidar": self.lidar, "tf": self.tf, "tf_static": self.tf_static, "odom": self.odom,
                 "clock": self.clock, "ground_truth": self.ground_truth}
        names.update({f"cameras.{c.name}.{k}": getattr(c, k) for c in self.cameras for k in ("image_topic",
                                                                                               "info_topic")})
        bad = {k: v for k, v in names.items() if not _TOPIC_NAME.match(v)}
        if bad:
            raise ValueError(f"topics: not a ROS topic name (relative 'a/b' or absolute '/a/b'; no '~' in a name "
                             f"shared by the nodes): {bad}")

    def in_root(self) -> TopicsConfig:
        """The same contract with every topic resolved in the root namespace (how a bag names them)."""
        cameras = tuple(dataclasses.replace(c, image_topic=root_topic(c.image_topic),
                                            info_topic=root_topic(c.info_topic)) for c in self.cameras)
        return dataclasses.replace(self, lidar=root_topic(self.lidar), tf=root_topic(self.tf),
                                   tf_static=root_topic(self.tf_static), odom=root_topic(self.odom),
                                   clock=root_topic(self.clock), ground_truth=root_topic(self.ground_truth),
                                   cameras=cameras)


@dataclass(frozen=True)
class EvalConfig:
    """The ``eval:`` section.

    Attributes:
        every_s: spacing of evaluated sweeps [s] (nuScenes keyframes: 0.5).
        static_rule: ``all_steps`` (MotionNet) or ``paper_code`` (see ``model.metrics``).
        slop_s: largest gap between an input offset and the sweep used for it [s].
        box_tolerance_s: a box set this close to a stamp is used as is, else neighbours are interpolated [s].
    """

    every_s: float = 0.5
    static_rule: Literal["all_steps", "paper_code"] = "all_steps"
    slop_s: float = 0.03
    box_tolerance_s: float = 0.001

    def __post_init__(self) -> None:
        require("eval.", "> 0", every_s=self.every_s, slop_s=self.slop_s)


@dataclass(frozen=True)
class Config:
    """The whole configuration; sections are filled from the YAML file's top-level keys of the same name."""

    grid: GridConfig = field(default_factory=GridConfig)
    topics: TopicsConfig = field(default_factory=TopicsConfig)
    labels: LabelsConfig = field(default_factory=LabelsConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    replay: ReplayConfig = field(default_factory=ReplayConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    promotion: PromotionConfig = field(default_factory=PromotionConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    sim: SimConfig = field(default_factory=SimConfig)


def _convert(value: Any, hint: Any, path: str) -> Any:
    origin = typing.get_origin(hint)
    if dataclasses.is_dataclass(hint):
        if isinstance(value, hint):
            return value
        if not isinstance(value, dict):
            raise ValueError(f"config {path}: expected a mapping for {hint.__name__}, got {value!r}")
        return from_dict(hint, value, path)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(hint)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(value, arg, path)
            except ValueError as err:
                errors.append(str(err))
        raise ValueError(f"config {path}: {value!r} matches none of {hint}: {errors}")
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"config {path}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{path}[{i}]") for i, v in enumerate(value))
        if len(args) != len(value):
            raise ValueError(f"config {path}: expected {len(args)} items, got {value!r}")
        return tuple(_convert(v, a, f"{path}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
    if origin is dict:
        if not isinstance(value, dict):
            raise ValueError(f"config {path}: expected a mapping, got {value!r}")
        _, val_hint = typing.get_args(hint)
        return {k: _convert(v, val_hint, f"{path}.{k}") for k, v in value.items()}
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"config {path}: expected a number, got {value!r}")
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"config {path}: expected an integer, got {value!r}")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ValueError(f"config {path}: expected true/false, got {value!r}")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise ValueError(f"config {path}: expected a string, got {value!r}")
        return value
    if typing.get_origin(hint) is typing.Literal:
        if value not in typing.get_args(hint):
            raise ValueError(f"config {path}: expected one of {typing.get_args(hint)}, got {value!r}")
        return value
    return value


def from_dict(cls: type, data: dict, path: str = "") -> Any:
    """Build dataclass ``cls`` from a mapping, recursively; unknown keys raise ValueError naming the key path."""
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - names)
    if unknown:
        where = path or "top level"
        raise ValueError(f"config {where}: unknown key(s) {unknown}; known: {sorted(names)}")
    kwargs = {k: _convert(v, hints[k], f"{path}.{k}" if path else k) for k, v in data.items()}
    return cls(**kwargs)


def to_dict(obj: Any) -> Any:
    """Plain (YAML/JSON-ready) form of a config dataclass: tuples become lists."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    return obj


def preset_path(preset: str | Path) -> Path:
    """The YAML file of a preset: a path to one, or a name of ``config/presets/NAME.yaml`` (under the working
    directory, else this repository's).

    Raises:
        FileNotFoundError: no such file; the message lists the known preset names.
    """
    given = Path(preset)
    if given.suffix in (".yaml", ".yml") or given.parent != Path("."):
        if not given.is_file():
            raise FileNotFoundError(f"preset file not found: {given}")
        return given
    folders = [Path.cwd() / PRESETS_DIR, Path(__file__).resolve().parents[2] / PRESETS_DIR]
    for folder in folders:
        if (folder / f"{preset}.yaml").is_file():
            return folder / f"{preset}.yaml"
    known = sorted({p.stem for folder in folders if folder.is_dir() for p in folder.glob("*.yaml")})
    raise FileNotFoundError(f"no preset {preset!r} in {PRESETS_DIR}/; known: {known}")


def _read_mapping(path: Path, what: str) -> dict:
    if not path.is_file():
        raise FileNotFoundError(f"{what} not found: {path}")
    loaded = yaml.safe_load(path.read_text()) or {}
    if not isinstance(loaded, dict):
        raise ValueError(f"{what} {path} must hold a mapping at top level, got {type(loaded).__name__}")
    return loaded


def load_config(path: str | Path | None = None, overrides: dict | None = None, *,
                presets: Sequence[str | Path] = ()) -> Config:
    """Load a ``Config`` from a YAML file (defaults for every missing key), lay each preset over it in order (a
    partial config of the same sections: a rig, a traffic mix, a realism setting; see ``preset_path``), then apply
    nested ``overrides``. Mappings merge key by key; any other value, lists included, is replaced."""
    data: dict = _read_mapping(Path(path), "config file") if path is not None else {}
    for preset in presets:
        data = _merge(data, _read_mapping(preset_path(preset), "preset file"))
    if overrides:
        data = _merge(data, overrides)
    return from_dict(Config, data)


def _merge(base: dict, extra: dict) -> dict:
    out = dict(base)
    for key, value in extra.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out
