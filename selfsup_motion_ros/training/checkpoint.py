"""Atomic, versioned model checkpoints that carry their config and what a resume needs.

Layout: ``<directory>/<name>-v000042.pt`` (``torch.save`` of a plain dict). A file appears under its final name only
through ``os.replace`` of a complete, fsynced temporary in the same directory (``.<name>-v000042.pt.<pid>.tmp``),
followed by an fsync of the directory, so a reader (the predictor hot-reloading) sees the previous set of checkpoints
or the new whole file, never a partial one, even if the saving process is killed. The latest checkpoint is the one
with the highest version: there is no separate pointer file that could disagree with the files present. One process
saves into a directory at a time (the trainer; rank 0 under DDP); any number may read.

A checkpoint refuses non-finite values (NaN never reaches the predictor) and carries a blake2b digest of the model
state, checked on load, so a damaged file is an error rather than silently wrong weights.
"""

from __future__ import annotations

import copy
import hashlib
import math
import os
import re
import secrets
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import torch

FORMAT = "selfsup_motion_ros.checkpoint"
FORMAT_VERSION = 1
DEFAULT_NAME = "motionnet"
_NAME_RE = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]*")
_PLAIN_SCALARS = (type(None), bool, int, float, str)


class CheckpointError(ValueError):
    """A file that is not a readable checkpoint of this format: truncated, corrupt, or foreign."""


@dataclass(frozen=True)
class Checkpoint:
    """One loaded checkpoint.

    checkpoint_id: the model id published with every prediction (``<name>-v<version>-<8 hex>``, unique across runs);
    model_state: ``module.state_dict()`` tensors; step / epoch: training progress at save; wall_time: unix time of the
    save [s]; config: the plain-dict config the model was trained with; extra: free-form plain data.
    """

    path: Path
    version: int
    checkpoint_id: str
    model_state: dict[str, torch.Tensor]
    optimizer_state: dict | None
    scheduler_state: dict | None
    config: dict
    step: int
    epoch: int
    wall_time: float
    extra: dict


def checkpoint_filename(name: str, version: int) -> str:
    """``<name>-v<version, 6+ digits>.pt``, e.g. ``motionnet-v000042.pt``."""
    _check_name(name)
    if isinstance(version, bool) or not isinstance(version, int) or version < 1:
        raise ValueError(f"checkpoint version must be a positive integer, got {version!r}")
    return f"{name}-v{version:06d}.pt"


def list_checkpoints(directory: str | Path, *, name: str = DEFAULT_NAME) -> list[tuple[int, Path]]:
    """(version, path) of the checkpoints ``<name>-v*.pt`` in ``directory``, oldest first; temporaries are skipped."""
    _check_name(name)
    directory = Path(directory)
    if not directory.is_dir():
        return []
    pattern = re.compile(re.escape(name) + r"-v(\d{6,})\.pt")
    found = []
    for entry in directory.iterdir():
        match = pattern.fullmatch(entry.name)
        if match and entry.is_file():
            found.append((int(match.group(1)), entry))
    return sorted(found)


def latest_checkpoint(directory: str | Path, *, name: str = DEFAULT_NAME) -> Path | None:
    """Path of the highest-version checkpoint in ``directory``, or None when there is none."""
    found = list_checkpoints(directory, name=name)
    return found[-1][1] if found else None


def save_checkpoint(directory: str | Path, *, model_state: Mapping[str, torch.Tensor],
                    optimizer_state: Mapping | None = None, scheduler_state: Mapping | None = None,
                    config: Mapping, step: int, epoch: int = 0, extra: Mapping | None = None,
                    name: str = DEFAULT_NAME, keep_last: int | None = None) -> Path:
    """Write the next version atomically and return its path; with ``keep_last=N`` delete all but the newest N.

    model_state: ``module.state_dict()``, every value a tensor; optimizer_state / scheduler_state: their
    ``state_dict()``; config: plain data (dict / list / str / numbers / bool / None); extra: plain data or tensors.
    Raises ValueError naming the entry when any tensor or float holds NaN or inf.
    """
    _check_name(name)
    _check_count("step", step, minimum=0)
    _check_count("epoch", epoch, minimum=0)
    if keep_last is not None:
        _check_count("keep_last", keep_last, minimum=1)
    model_state = _check_model_state(model_state)
    if not isinstance(config, Mapping):
        raise ValueError(f"config must be a mapping (plain dict), got {type(config).__name__}")
    _check_plain("config", config, allow_tensors=False)
    extra = {} if extra is None else extra
    for label, state in (("optimizer_state", optimizer_state), ("scheduler_state", scheduler_state),
                         ("extra", extra)):
        _check_plain(label, state, allow_tensors=True)
    for label, state in (("model_state", model_state), ("optimizer_state", optimizer_state),
                         ("scheduler_state", scheduler_state), ("extra", extra)):
        _check_finite(label, state)

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    _remove_stale_temporaries(directory, name=name)
    existing = list_checkpoints(directory, name=name)
    version = existing[-1][0] + 1 if existing else 1
    record = {
        "format": FORMAT, "format_version": FORMAT_VERSION, "version": version,
        "checkpoint_id": f"{name}-v{version:06d}-{secrets.token_hex(4)}",
        "model_state": model_state, "model_digest": _state_digest(model_state),
        "optimizer_state": _plain_copy(optimizer_state), "scheduler_state": _plain_copy(scheduler_state),
        "config": _plain_copy(config), "step": step, "epoch": epoch, "wall_time": time.time(),
        "extra": _plain_copy(extra),
    }
    path = directory / checkpoint_filename(name, version)
    _atomic_save(record, path)
    if keep_last is not None:
        for _, old in list_checkpoints(directory, name=name)[:-keep_last]:
            old.unlink(missing_ok=True)
        _fsync_directory(directory)
    return path


def load_checkpoint(path_or_dir: str | Path, *, map_location: str | torch.device = "cpu",
                    name: str = DEFAULT_NAME) -> Checkpoint:
    """Load a checkpoint file, or the latest ``<name>`` checkpoint of a directory.

    Raises FileNotFoundError when there is none, CheckpointError when the file is truncated, corrupt or foreign.
    """
    path = Path(path_or_dir)
    if path.is_dir():
        latest = latest_checkpoint(path, name=name)
        if latest is None:
            raise FileNotFoundError(f"no {name}-v*.pt checkpoint in {path}")
        path = latest
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    try:
        record = torch.load(path, map_location=map_location, weights_only=True)
    except OSError:
        raise
    except Exception as err:  # torch raises RuntimeError, UnpicklingError, EOFError... for damaged archives
        raise CheckpointError(f"{path}: not a readable checkpoint (truncated or corrupt?): "
                              f"{type(err).__name__}: {err}") from err
    return _checkpoint_from_record(record, path)


def load_newest_readable(directory: str | Path, *, map_location: str | torch.device = "cpu",
                         name: str = DEFAULT_NAME) -> tuple[Checkpoint, list[str]]:
    """The newest checkpoint of ``directory`` that loads, and one line per newer one that did not (truncated by a
    crash or a full disk, corrupt): a damaged newest file falls back to the previous good version.

    Raises:
        FileNotFoundError: no checkpoint in ``directory``. CheckpointError: none of them is readable.
    """
    found = list_checkpoints(directory, name=name)
    if not found:
        raise FileNotFoundError(f"no {name}-v*.pt checkpoint in {directory}")
    unreadable: list[str] = []
    for _, path in reversed(found):
        try:
            return load_checkpoint(path, map_location=map_location, name=name), unreadable
        except CheckpointError as err:
            unreadable.append(str(err))
    raise CheckpointError(f"none of the {len(found)} checkpoints in {directory} is readable: {unreadable[0]}")


# Config keys that older checkpoints carry and this code no longer reads. None shapes the model, so they are dropped
# on load and the current configuration's value applies.
_RETIRED_CONFIG_KEYS = (
    ("labels", "window", "ego_box_x"),  # the labels' ego box was in the LiDAR frame; now ego_x_range in base_link
    ("labels", "window", "ego_box_y"),
)


def _without_retired_keys(config: dict) -> dict:
    config = copy.deepcopy(config)
    for *parents, key in _RETIRED_CONFIG_KEYS:
        section = config
        for name in parents:
            section = section.get(name) if isinstance(section, dict) else None
        if isinstance(section, dict):
            section.pop(key, None)
    return config


def _checkpoint_from_record(record: object, path: Path) -> Checkpoint:
    if not isinstance(record, dict) or record.get("format") != FORMAT:
        found = record.get("format") if isinstance(record, dict) else type(record).__name__
        raise CheckpointError(f"{path}: not a {FORMAT} file (found {found!r})")
    if record.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"{path}: checkpoint format version {record.get('format_version')!r}, "
                              f"this code reads version {FORMAT_VERSION}")
    digest = _state_digest(record["model_state"])
    if digest != record["model_digest"]:
        raise CheckpointError(f"{path}: model state digest {digest} does not match the stored "
                              f"{record['model_digest']} (corrupt file)")
    return Checkpoint(path=path, version=record["version"], checkpoint_id=record["checkpoint_id"],
                      model_state=record["model_state"], optimizer_state=record["optimizer_state"],
                      scheduler_state=record["scheduler_state"], config=_without_retired_keys(record["config"]),
                      step=record["step"],
                      epoch=record["epoch"], wall_time=record["wall_time"], extra=record["extra"])


def _atomic_save(record: dict, path: Path) -> None:
    """torch.save into a temporary beside ``path``, fsync it, rename it over ``path``, fsync the directory."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as handle:
            torch.save(record, handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync_directory(path.parent)


def _fsync_directory(directory: Path) -> None:
    """Make a rename / unlink in ``directory`` durable (POSIX: the entry lives in the directory's own data)."""
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _remove_stale_temporaries(directory: Path, *, name: str) -> None:
    """Delete temporaries left by a saver that was killed (one saver per directory, so none is in progress)."""
    pattern = re.compile(r"\." + re.escape(name) + r"-v\d{6,}\.pt\.\d+\.tmp")
    for entry in directory.iterdir():
        if pattern.fullmatch(entry.name):
            entry.unlink(missing_ok=True)


def _state_digest(state: Mapping[str, torch.Tensor]) -> str:
    """blake2b-128 hex of names, dtypes, shapes and bytes of a state dict's tensors, in name order."""
    digest = hashlib.blake2b(digest_size=16)
    for key in sorted(state):
        tensor = state[key].detach().cpu().contiguous()
        digest.update(f"{key}|{tensor.dtype}|{tuple(tensor.shape)}|".encode())
        digest.update(tensor.reshape(-1).view(torch.uint8).numpy())
    return digest.hexdigest()


def _check_model_state(model_state: Mapping) -> dict[str, torch.Tensor]:
    if not isinstance(model_state, Mapping) or not model_state:
        raise ValueError(f"model_state must be a non-empty mapping of name -> tensor, got {type(model_state).__name__}")
    for key, value in model_state.items():
        if not isinstance(key, str) or not isinstance(value, torch.Tensor):
            raise ValueError(f"model_state entry {key!r} must map a str to a tensor, got {type(value).__name__}")
    return {key: value.detach() for key, value in model_state.items()}


def _check_finite(label: str, value: object) -> None:
    """ValueError naming the first entry (dotted path under ``label``) that holds NaN or inf."""
    if isinstance(value, torch.Tensor):
        if (value.is_floating_point() or value.is_complex()) and not bool(torch.isfinite(value).all()):
            bad = int((~torch.isfinite(value)).sum())
            raise ValueError(f"refusing to checkpoint non-finite values: {label} has {bad} NaN/inf of "
                             f"{value.numel()} (shape {tuple(value.shape)})")
    elif isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"refusing to checkpoint non-finite values: {label} = {value}")
    elif isinstance(value, Mapping):
        for key, item in value.items():
            _check_finite(f"{label}.{key}", item)
    elif isinstance(value, (list, tuple)):
        for index, item in enumerate(value):
            _check_finite(f"{label}[{index}]", item)


def _check_plain(label: str, value: object, *, allow_tensors: bool) -> None:
    """ValueError naming the entry that is not plain data (what ``torch.load(weights_only=True)`` can read back)."""
    if isinstance(value, _PLAIN_SCALARS) or (allow_tensors and isinstance(value, torch.Tensor)):
        return
    if isinstance(value, Mapping):
        for key, item in value.items():
            if not isinstance(key, (str, int)):
                raise ValueError(f"{label} key {key!r} must be a str or int, got {type(key).__name__}")
            _check_plain(f"{label}.{key}", item, allow_tensors=allow_tensors)
    elif isinstance(value, (list, tuple)):
        for index, item in enumerate(value):
            _check_plain(f"{label}[{index}]", item, allow_tensors=allow_tensors)
    else:
        raise ValueError(f"{label} must be plain data (dict, list, str, number, bool, None), "
                         f"got {type(value).__name__}: {value!r}")


def _plain_copy(value: object) -> object:
    """Mappings as plain dicts (OrderedDict / frozen mappings load back under weights_only as dicts anyway)."""
    if isinstance(value, Mapping):
        return {key: _plain_copy(item) for key, item in value.items()}
    if isinstance(value, list):
        return [_plain_copy(item) for item in value]
    return value


def _check_name(name: str) -> None:
    if not isinstance(name, str) or not _NAME_RE.fullmatch(name):
        raise ValueError(f"checkpoint name must match {_NAME_RE.pattern}, got {name!r}")


def _check_count(label: str, value: int, *, minimum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"{label} must be an integer >= {minimum}, got {value!r}")
