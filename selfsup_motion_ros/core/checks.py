"""One validator for the numeric bounds of config sections and settings, so every bad value gets the same message:
``<where><name> must be <rule>, got <value>``."""

from __future__ import annotations

import dataclasses
import math
import operator

_OPERATORS = {">": operator.gt, ">=": operator.ge}


class InputError(ValueError):
    """Bad data, not a bug: a window, sweep or message that cannot be used (non-finite points, frames that do not
    match, an unreadable payload). Workers skip and count these; every other error is left to surface."""


def require(where: str, rule: str, **values: float) -> None:
    """Raise ValueError for the first of ``values`` that breaks ``rule`` or is not finite (inf passes no bound
    here: it would only fail later, far from the setting that caused it).

    Args:
        where: prefix naming the section, e.g. ``"train."`` or ``"trainer: "``.
        rule: ``"> 0"``, ``">= 0"``, ``">= 1"``, ... (an operator of ``>``, ``>=`` and a number).
        values: name=value pairs to check.
    """
    op_name, _, bound = rule.partition(" ")
    if op_name not in _OPERATORS or not bound:
        raise ValueError(f"rule must be '> N' or '>= N', got {rule!r}")
    check, limit = _OPERATORS[op_name], float(bound)
    for name, value in values.items():
        if not check(value, limit) or (isinstance(value, float) and not math.isfinite(value)):
            raise ValueError(f"{where}{name} must be {rule}, got {value!r}")


@dataclasses.dataclass(frozen=True)
class Bounds:
    """What values a setting takes: numeric bounds (``at_least <= v``, ``above < v``, ``v <= at_most``) or
    ``choices``. One source for the settings' own check (``check_settings``) and their ROS parameter descriptors."""

    at_least: float | None = None
    above: float | None = None
    at_most: float | None = None
    choices: tuple[str, ...] = ()

    def rule(self) -> str:
        """The rule in words, e.g. ``>= 1``, ``> 0 and <= 1``, ``one of ('torch', 'onnxruntime')``."""
        if self.choices:
            return f"one of {self.choices}"
        parts = [f">= {self.at_least:g}" if self.at_least is not None else "",
                 f"> {self.above:g}" if self.above is not None else "",
                 f"<= {self.at_most:g}" if self.at_most is not None else ""]
        return " and ".join(p for p in parts if p)

    def admits(self, value: object) -> bool:
        if self.choices:
            return value in self.choices
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            return False
        return ((self.at_least is None or value >= self.at_least) and (self.above is None or value > self.above)
                and (self.at_most is None or value <= self.at_most))


def setting(default: object, *, at_least: float | None = None, above: float | None = None,
            at_most: float | None = None, choices: tuple[str, ...] = (), live: bool = False):
    """A settings dataclass field with its bounds; ``live`` settings may change while a node runs (its parameter is
    writable and validated by the same bounds), the others are read at start."""
    bounds = Bounds(at_least=at_least, above=above, at_most=at_most, choices=tuple(choices))
    return dataclasses.field(default=default, metadata={"bounds": bounds, "live": live})


def field_bounds(field: dataclasses.Field) -> Bounds | None:
    return field.metadata.get("bounds")


def check_settings(settings: object, where: str) -> None:
    """Raise ValueError ``<where><name> must be <rule>, got <value>`` for the first field of a settings dataclass
    whose value its ``setting`` bounds do not admit (non-finite numbers never pass)."""
    for field in dataclasses.fields(settings):
        bounds = field_bounds(field)
        value = getattr(settings, field.name)
        if bounds is not None and not bounds.admits(value):
            raise ValueError(f"{where}{field.name} must be {bounds.rule()}, got {value!r}")
