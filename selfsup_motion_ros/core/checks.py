"""One validator for the numeric bounds of config sections and settings, so every bad value gets the same message:
``<where><name> must be <rule>, got <value>``."""

from __future__ import annotations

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
