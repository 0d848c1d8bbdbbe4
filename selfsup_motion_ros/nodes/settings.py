"""Settings of the online nodes: plain dataclasses (no rclpy), declared as ROS parameters by ``nodes.params``.

Shared sections (topics, grid, model, labels, loss, replay buffer) come from the YAML named by ``config_file``.
"""

from __future__ import annotations

from dataclasses import dataclass

from selfsup_motion_ros.inference import PRECISIONS


@dataclass(frozen=True)
class PredictorSettings:
    """The predictor node (LiDAR + poses -> BEV motion).

    Attributes:
        config_file: YAML with the shared sections ("" = built-in defaults).
        checkpoint: a checkpoint file, or a directory whose newest checkpoint is used and watched for new versions.
        reload_period_s: how often the checkpoint directory is checked for a newer version [s].
        num_threads: torch intra-op threads (the three nodes share the machine's cores).
        precision / fold_bn / channels_last: the inference path (``inference.InferenceSettings``).
        slop_s: largest gap between an input offset and the sweep used for it [s].
        max_rate_hz: at most this many predictions per second (0 = every sweep it can keep up with).
        output_prefix: namespace of the output topics.
        view_horizon_s: horizon shown by the speed / moving grids, arrows and flow image [s].
        max_speed_mps: speed at 100 in the speed grid and full saturation in the flow image.
        min_speed_mps: speed above which a cell counts as moving.
        arrow_stride: one arrow per this many cells along each axis.
        diagnostics_period_s: period of the DiagnosticArray [s].
    """

    config_file: str = ""
    checkpoint: str = ""
    reload_period_s: float = 2.0
    num_threads: int = 1
    precision: str = "fp32"
    fold_bn: bool = True
    channels_last: bool = False
    slop_s: float = 0.03
    max_rate_hz: float = 0.0
    output_prefix: str = "/motion"
    view_horizon_s: float = 1.0
    max_speed_mps: float = 20.0
    min_speed_mps: float = 0.5
    arrow_stride: int = 4
    diagnostics_period_s: float = 1.0

    def __post_init__(self) -> None:
        if not self.checkpoint:
            raise ValueError("predictor: parameter 'checkpoint' (a checkpoint file or directory) is required")
        if self.precision not in PRECISIONS:
            raise ValueError(f"predictor: precision must be one of {PRECISIONS}, got {self.precision!r}")
        if self.num_threads < 1:
            raise ValueError(f"predictor: num_threads must be >= 1, got {self.num_threads}")
        for name in ("reload_period_s", "slop_s", "diagnostics_period_s", "max_speed_mps"):
            if not getattr(self, name) > 0:
                raise ValueError(f"predictor: {name} must be > 0, got {getattr(self, name)}")
