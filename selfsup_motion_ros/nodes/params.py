"""ROS parameters of a node from a settings dataclass: one parameter per field, defaults from the dataclass.

So a node's settings come from ``--ros-args --params-file`` (the launch YAML) or ``-p name:=value``, and are validated
by the dataclass exactly as when the same settings are built offline. A field's bounds (``core.checks.setting``) become
its descriptor's integer or floating-point range. Most settings are read once, at start, and their parameters are
read-only, so ``ros2 param set`` on a running node fails with that reason instead of "succeeding" with no effect; the
``live`` ones take a new value while the node runs when the dataclass accepts it, and are refused with its reason
otherwise.
"""

from __future__ import annotations

import dataclasses
import inspect
import re
import sys
from typing import Any, Callable, TypeVar

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.exceptions import InvalidParameterValueException
from rclpy.node import Node
from rclpy.parameter import Parameter

from selfsup_motion_ros.core.checks import field_bounds

T = TypeVar("T")
ROS_OWN_PARAMETERS = frozenset({"use_sim_time", "start_type_description_service"})


def declare_settings(node: Node, cls: type[T], *, on_change: Callable[[T], None] | None = None,
                     **defaults: Any) -> T:
    """Declare every field of dataclass ``cls`` as a parameter of ``node`` and build ``cls`` from their values.

    ``defaults`` override the dataclass defaults (e.g. from a test); tuples are declared as ROS arrays. With
    ``on_change``, the ``live`` fields are writable: a set that the dataclass accepts calls ``on_change`` with the new
    settings, one it refuses is refused with its reason. Without it, every parameter is read-only.

    Raises:
        ValueError: a parameter given to the node (``-p``, ``--params-file``, ``defaults``) that it does not have,
            naming it and the known ones (a misspelt setting must not be ignored silently), or a value out of range.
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
        descriptor = parameter_descriptor(cls, f, descriptions.get(f.name, f.name),
                                          live=on_change is not None and f.metadata.get("live", False))
        initial = list(default) if is_tuple else default
        if is_tuple and not default:  # an empty list would be declared as a byte array: name the element type
            initial = _ARRAY_TYPES[_element_type(f.type)]
        try:
            value = node.declare_parameter(f.name, initial, descriptor).value
        except InvalidParameterValueException:  # out of the descriptor's range: the dataclass's own words
            given = node._parameter_overrides[f.name].value if f.name in node._parameter_overrides else default
            raise ValueError(f"{node.get_name()}: {f.name} must be {field_bounds(f).rule()}, got {given!r}") from None
        values[f.name] = _setting_value(value, is_tuple)
    settings = cls(**values)
    if on_change is not None:
        _watch_live_settings(node, settings, on_change)
    return settings


def parameter_descriptor(cls: type, f: dataclasses.Field, description: str, *, live: bool) -> ParameterDescriptor:
    """The descriptor of setting ``f``: its description, read-only unless ``live``, and its bounds as a range."""
    bounds = field_bounds(f)
    when = "may be set while running" if live else "read at start"
    descriptor = ParameterDescriptor(read_only=not live, description=f"{description} ({cls.__name__}.{f.name}; {when})",
                                     additional_constraints=bounds.rule() if bounds else "")
    if bounds is None or bounds.choices:
        return descriptor
    low = bounds.at_least if bounds.at_least is not None else bounds.above  # ranges are closed: the dataclass
    if str(f.type) == "int":                                                 # refuses the strict end itself
        low = int(low) + (bounds.above is not None) if low is not None else -2 ** 63
        high = int(bounds.at_most) if bounds.at_most is not None else 2 ** 63 - 1
        descriptor.integer_range = [IntegerRange(from_value=low, to_value=high, step=1)]
    elif str(f.type) == "float":
        descriptor.floating_point_range = [FloatingPointRange(
            from_value=float(low) if low is not None else -sys.float_info.max,
            to_value=float(bounds.at_most) if bounds.at_most is not None else sys.float_info.max, step=0.0)]
    return descriptor


def _setting_value(value: Any, is_tuple: bool) -> Any:
    return (tuple(value) if value is not None else ()) if is_tuple else value


def _watch_live_settings(node: Node, settings: Any, on_change: Callable[[Any], None]) -> None:
    """Validate sets of the live parameters with the dataclass (on-set), then hand the new settings over (post-set).
    Read-only parameters never get here: rclpy refuses them first."""
    current = {"settings": settings}
    fields = {f.name: f for f in dataclasses.fields(settings)}

    def changed(parameters: list[Parameter]) -> Any:
        changes = {p.name: _setting_value(p.value, isinstance(getattr(current["settings"], p.name), tuple))
                   for p in parameters if p.name in fields}
        return dataclasses.replace(current["settings"], **changes)

    def validate(parameters: list[Parameter]) -> SetParametersResult:
        try:
            changed(parameters)
        except (ValueError, TypeError) as err:
            return SetParametersResult(successful=False, reason=str(err))
        return SetParametersResult(successful=True)

    def apply(parameters: list[Parameter]) -> None:
        current["settings"] = changed(parameters)
        on_change(current["settings"])
        node.get_logger().info("set: " + ", ".join(f"{p.name}={p.value!r}" for p in parameters if p.name in fields))

    node.add_on_set_parameters_callback(validate)
    node.add_post_set_parameters_callback(apply)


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
    rows = ["| parameter | type | default | values | set while running | description |",
            "| --- | --- | --- | --- | --- | --- |"]
    for f in dataclasses.fields(cls):
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        kind = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
        text = descriptions.get(f.name, "").replace("|", "\\|")
        bounds = field_bounds(f)
        rule = bounds.rule().replace("|", "\\|") if bounds else ""
        live = "yes" if f.metadata.get("live", False) else ""
        rows.append(f"| `{f.name}` | {kind} | `{default!r}` | {rule} | {live} | {text} |")
    return "\n".join(rows)


def topic_table(cls: type) -> str:
    """A markdown table of a node's inputs and outputs (``cls.TOPICS``): direction, default name, type, set by."""
    rows = ["| | topic | type | name set by | what |", "| --- | --- | --- | --- | --- |"]
    for t in cls.TOPICS:
        rows.append(f"| {t.direction} | `{t.name}` | `{t.type}` | {t.set_by} | {t.description} |")
    return "\n".join(rows)


def node_help(node: str, cls: type) -> str:
    """``--help`` of a node: what it is, its topics and its parameters."""
    summary = (inspect.getdoc(cls) or "").split("\n\n")[0]
    return "\n".join([f"{node}: {' '.join(summary.split())}", "", "Topics (relative names resolve in the node's "
                      "namespace):", topic_table(cls), "", "Parameters (--ros-args -p NAME:=VALUE or --params-file "
                      "FILE):", parameter_table(cls), ""])


NODE_SETTINGS = ("predictor", "labeler", "trainer", "bag_player", "recorder")


def settings_of(node: str) -> type:
    from selfsup_motion_ros.nodes import settings

    return {"predictor": settings.PredictorSettings, "labeler": settings.LabelerSettings,
            "trainer": settings.TrainerSettings, "bag_player": settings.PlayerSettings,
            "recorder": settings.RecorderSettings}[node]


def parameters_page() -> str:
    """docs/parameters.md: every node's topics and parameters, from the settings dataclasses (so the page cannot
    drift)."""
    parts = ["# Node topics and parameters", "",
             "Generated from `selfsup_motion_ros/nodes/settings.py` by `python -m selfsup_motion_ros.nodes.params > "
             "docs/parameters.md` (a test checks that it is current; another that each node publishes and subscribes "
             "what its table says); `python -m selfsup_motion_ros.nodes.NODE --help` prints the same for one node. "
             "Relative topic names resolve in the node's namespace. Every parameter is read at start (`-p NAME:=VALUE` "
             "or the launch file's `ros__parameters`); a value outside its values (also the descriptor's range) or an "
             "unknown name is an error. Those marked *set while running* take `ros2 param set` on a running node "
             "when the value is valid (a bad one is refused with the reason); the others are read-only."]
    for name in NODE_SETTINGS:
        cls = settings_of(name)
        summary = " ".join((inspect.getdoc(cls) or "").split("\n\n")[0].split())
        parts += ["", f"## {name}", "", summary, "", topic_table(cls), "", parameter_table(cls)]
    return "\n".join(parts) + "\n"


if __name__ == "__main__":
    print(parameters_page(), end="")
