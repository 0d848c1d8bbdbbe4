"""The whole configuration: one ``Config`` composed of the section each stage owns, loaded from YAML.

Every section is a frozen dataclass of its stage (``labels/config.py``, ``model/config.py``, ...); the YAML file's
top-level keys have the sections' names. Unknown keys and wrong types are rejected with the offending key path
(``core.config.from_dict``), so that a typo in config/*.yaml is an error, not a silently ignored setting.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from selfsup_motion_ros.core.bev import GridConfig
from selfsup_motion_ros.core.config import from_dict, merge_mappings
from selfsup_motion_ros.core.topics import TopicsConfig
from selfsup_motion_ros.evaluation.config import EvalConfig
from selfsup_motion_ros.labels.config import LabelsConfig
from selfsup_motion_ros.model.config import LossConfig, ModelConfig
from selfsup_motion_ros.sim.config import SimConfig
from selfsup_motion_ros.training.config import PromotionConfig, ReplayConfig, TrainConfig

PRESETS_DIR = Path("config") / "presets"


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
    folders = [Path.cwd() / PRESETS_DIR, Path(__file__).resolve().parents[1] / PRESETS_DIR]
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
        data = merge_mappings(data, _read_mapping(preset_path(preset), "preset file"))
    if overrides:
        data = merge_mappings(data, overrides)
    return from_dict(Config, data)
