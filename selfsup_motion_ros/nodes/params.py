"""ROS parameters of a node from a settings dataclass: one parameter per field, defaults from the dataclass.

So a node's settings come from ``--ros-args --params-file`` (the launch YAML) or ``-p name:=value``, and are validated
by the dataclass exactly as when the same settings are built offline.
"""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

from rclpy.node import Node

T = TypeVar("T")


def declare_settings(node: Node, cls: type[T], **defaults: Any) -> T:
    """Declare every field of dataclass ``cls`` as a parameter of ``node`` and build ``cls`` from their values.

    ``defaults`` override the dataclass defaults (e.g. from a test); tuples are declared as ROS arrays.
    """
    values = {}
    for f in dataclasses.fields(cls):
        if f.name in defaults:
            default = defaults[f.name]
        elif f.default is not dataclasses.MISSING:
            default = f.default
        else:
            default = f.default_factory()
        is_tuple = isinstance(default, tuple)
        value = node.declare_parameter(f.name, list(default) if is_tuple else default).value
        values[f.name] = tuple(value) if is_tuple else value
    return cls(**values)
