"""The ``eval:`` config section: which sweeps are evaluated and how."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from selfsup_motion_ros.core.checks import require


@dataclass(frozen=True)
class EvalConfig:
    """The ``eval:`` section.

    Attributes:
        every_s: spacing of evaluated sweeps [s] (nuScenes keyframes: 0.5).
        static_rule: ``all_steps`` (MotionNet) or ``paper_code`` (see ``model.metrics``).
        slop_s: largest gap between an input offset and the sweep used for it [s].
        box_tolerance_s: a box set this close to a stamp is used as is, else neighbours are interpolated [s].
        box_margin_m: a ground-truth box owns the points this close outside its sides and top
            (``core.geometry.points_in_boxes``): for the cell motion, the oracle labels and the label quality [m].
    """

    every_s: float = 0.5
    static_rule: Literal["all_steps", "paper_code"] = "all_steps"
    slop_s: float = 0.03
    box_tolerance_s: float = 0.001
    box_margin_m: float = 0.1

    def __post_init__(self) -> None:
        require("eval.", "> 0", every_s=self.every_s, slop_s=self.slop_s)
        require("eval.", ">= 0", box_margin_m=self.box_margin_m)
