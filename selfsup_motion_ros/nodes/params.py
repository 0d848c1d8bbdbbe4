"""ROS parameters of a node from a settings dataclass: one parameter per field, defaults from the dataclass.

So a node's settings come from ``--ros-args --params-file`` (the launch YAML) or ``-p name:=value``, and are validated
by the dataclass exactly as when the same settings are built offline. They are read once, at start: every parameter
is declared read-only, so ``ros2 param set`` on a running node fails with that reason instead of "succeeding" with
no effect.
"""

from __future__ import annotations

import dataclasses
import inspect
import re
from typing import Any, TypeVar

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.parameter import Parameter

T = TypeVar("T")
ROS_OWN_PARAMETERS = frozenset({"use_sim_time", "start_type_description_service"})


def declare_settings(node: Node, cls: type[T], **defaults: Any) -> T:
    """Declare every field of dataclass ``cls`` as a parameter of ``node`` and build ``cls`` from their values.

    ``defaults`` override the dataclass defaults (e.g. from a test); tuples are declared as ROS arrays.

    Raises:
        ValueError: a parameter given to the node (``-p``, ``--params-file``, ``defaults``) that it does not have,
            naming it and the known ones: a misspelt setting must not be ignored silently.
    """
    known = {f.name for f in dataclasses.fields(cls)}
    # rclpy keeps the overrides of undeclared parameters without a word; ROS's own parameters are not ours to check.
    given = set(getattr(node, "_parameter_overrides", {}) or {}) | set(defaults)
    unknown = sorted(n for n in given - known - ROS_OWN_PARAMETERS if not n.startswith("qos_overrides."))
    if unknown:
        raise ValueError(f"{node.get_name()}: unknown parameter(s) {unknown}; known: {sorted(known)}")
    values = {}
    descriptions = field_descriptions(cls)
    for f in dataclasses.fields(cls):
        if f.name in defaults:
            default = defaults[f.name]
        elif f.default is not dataclasses.MISSING:
            default = f.default
        else:
            default = f.default_factory()
        is_tuple = isinstance(default, tuple)
        descriptor = ParameterDescriptor(read_only=True, description=f"{descriptions.get(f.name, f.name)} "
                                                                     f"({cls.__name__}.{f.name}; read at start)")
        initial = list(default) if is_tuple else default
        if is_tuple and not default:  # an empty list would be declared as a byte array: name the element type
            initial = _ARRAY_TYPES[_element_type(f.type)]
        value = node.declare_parameter(f.name, initial, descriptor).value
        values[f.name] = (tuple(value) if value is not None else ()) if is_tuple else value
    return cls(**values)


_ARRAY_TYPES = {"str": Parameter.Type.STRING_ARRAY, "float": Parameter.Type.DOUBLE_ARRAY,
                "int": Parameter.Type.INTEGER_ARRAY, "bool": Parameter.Type.BOOL_ARRAY}


def _element_type(annotation: Any) -> str:
    """``str`` of ``tuple[str, ...]`` (annotations are strings under ``from __future__ import annotations``)."""
    match = re.fullmatch(r"tuple\[(\w+), \.\.\.\]", str(annotation))
    if match is None or match[1] not in _ARRAY_TYPES:
        raise ValueError(f"a tuple setting must be annotated tuple[str|float|int|bool, ...], got {annotation!r}")
    return match[1]


def field_descriptions(cls: type) -> dict[str, str]:
    """Field name -> its description in the ``Attributes:`` section of the dataclass's docstring (one entry may name
    several fields: ``a / b / c: text``); continuation lines are joined."""
    doc = inspect.getdoc(cls) or ""
    section = doc.split("Attributes:", 1)[1] if "Attributes:" in doc else ""
    out: dict[str, str] = {}
    names: list[str] = []
    for line in section.splitlines():
        entry = re.match(r"^    ([a-z_][a-z0-9_ /]*):\s*(.*)$", line)
        if entry:
            names = [n.strip() for n in entry[1].split("/")]
            for name in names:
                out[name] = entry[2].strip()
        elif line.startswith("        ") and names:
            for name in names:
                out[name] = f"{out[name]} {line.strip()}"
        elif line.strip():
            names = []
    return out


def parameter_table(cls: type) -> str:
    """A markdown table of a settings dataclass's parameters: name, type, default, description."""
    descriptions = field_descriptions(cls)
    rows = ["| parameter | type | default | description |", "| --- | --- | --- | --- |"]
    for f in dataclasses.fields(cls):
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        kind = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
        text = descriptions.get(f.name, "").replace("|", "\\|")
        rows.append(f"| `{f.name}` | {kind} | `{default!r}` | {text} |")
    return "\n".join(rows)


def parameters_page() -> str:
    """docs/parameters.md: every node's parameters, from the settings dataclasses (so the page cannot drift)."""
    from selfsup_motion_ros.nodes import settings

    parts = ["# Node parameters", "",
             "Generated from `selfsup_motion_ros/nodes/settings.py` by `python -m selfsup_motion_ros.nodes.params > "
             "docs/parameters.md` (a test checks that it is current). Every parameter is read at start (`-p NAME:=VALUE` "
             "or the launch file's `ros__parameters`) and read-only while the node runs; an unknown name is an error."]
    for name, cls in (("predictor", settings.PredictorSettings), ("labeler", settings.LabelerSettings),
                      ("trainer", settings.TrainerSettings), ("bag_player", settings.PlayerSettings),
                      ("recorder", settings.RecorderSettings)):
        summary = (inspect.getdoc(cls) or "").splitlines()[0]
        parts += ["", f"## {name}", "", summary, "", parameter_table(cls)]
    return "\n".join(parts) + "\n"


if __name__ == "__main__":
    print(parameters_page(), end="")
