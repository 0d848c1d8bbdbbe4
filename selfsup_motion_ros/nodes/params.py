"""ROS parameters of a node from a settings dataclass: one parameter per field, defaults from the dataclass.

So a node's settings come from ``--ros-args --params-file`` (the launch YAML) or ``-p name:=value``, and are validated
by the dataclass exactly as when the same settings are built offline. They are read once, at start: every parameter
is declared read-only, so ``ros2 param set`` on a running node fails with that reason instead of "succeeding" with
no effect.
"""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node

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
    for f in dataclasses.fields(cls):
        if f.name in defaults:
            default = defaults[f.name]
        elif f.default is not dataclasses.MISSING:
            default = f.default
        else:
            default = f.default_factory()
        is_tuple = isinstance(default, tuple)
        descriptor = ParameterDescriptor(read_only=True, description=f"{cls.__name__}.{f.name}, read at start "
                                                                     f"(-p NAME:=VALUE or a params file)")
        value = node.declare_parameter(f.name, list(default) if is_tuple else default, descriptor).value
        values[f.name] = tuple(value) if is_tuple else value
    return cls(**values)
