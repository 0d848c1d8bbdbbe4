"""Settings of the online nodes: plain dataclasses (no rclpy), declared as ROS parameters by ``nodes.params``.

Shared sections (topics, grid, model, labels, loss, replay buffer) come from the YAML named by ``config_file``.
"""

from __future__ import annotations

import math

from dataclasses import dataclass

from selfsup_motion_ros.core.checks import require
from selfsup_motion_ros.inference import InferenceSettings


@dataclass(frozen=True)
class PredictorSettings:
    """The predictor node (LiDAR + poses -> BEV motion).

    Attributes:
        config_file: YAML with the shared sections ("" = built-in defaults).
        checkpoint: a checkpoint file, or a directory whose newest checkpoint is used and watched for new versions.
        reload_period_s: how often the checkpoint directory is checked for a newer version [s].
        num_threads: torch intra-op threads (the three nodes share the machine's cores).
        runtime / precision / fold_bn / channels_last: the inference path (``inference.InferenceSettings``):
            ``torch`` or ``onnxruntime``; ``fp32`` or ``bf16``.
        slop_s: largest gap between an input offset and the sweep used for it [s].
        max_rate_hz: at most this many predictions per second (0 = every sweep it can keep up with).
        cpu_share: with > 0, also at most as many predictions per second as keep this share of one core busy at the
            worker's measured compute time (the rate follows the model's own latency on this machine; diagnostics
            ``rate_limit_hz``); 0 = no such limit.
        output_prefix: namespace of the output topics.
        view_horizon_s: horizon shown by the speed / moving grids, arrows and flow image [s].
        max_speed_mps: speed at 100 in the speed grid and full saturation in the flow image.
        min_speed_mps: speed above which a cell counts as moving.
        arrow_stride: one arrow per this many cells along each axis.
        diagnostics_period_s: period of the DiagnosticArray [s].
        sensor_reliability: QoS of the LiDAR subscription, ``reliable`` or ``best_effort`` (``nodes.ros_types``).
        stall_s: health is ERROR when sweeps have come in for this long without a prediction (0 = no watchdog).
    """

    config_file: str = ""
    checkpoint: str = ""
    reload_period_s: float = 2.0
    num_threads: int = 1
    runtime: str = "torch"
    precision: str = "fp32"
    fold_bn: bool = True
    channels_last: bool = False
    slop_s: float = 0.03
    max_rate_hz: float = 0.0
    cpu_share: float = 0.0
    output_prefix: str = "/motion"
    view_horizon_s: float = 1.0
    max_speed_mps: float = 20.0
    min_speed_mps: float = 0.5
    arrow_stride: int = 4
    diagnostics_period_s: float = 1.0
    sensor_reliability: str = "reliable"
    stall_s: float = 10.0

    def __post_init__(self) -> None:
        if not self.checkpoint:
            raise ValueError("predictor: parameter 'checkpoint' (a checkpoint file or directory) is required")
        try:  # the inference path's own rules (runtime, precision and what goes together)
            InferenceSettings(runtime=self.runtime, precision=self.precision)
        except ValueError as err:
            raise ValueError(f"predictor: {err}") from None
        require("predictor: ", ">= 1", num_threads=self.num_threads, arrow_stride=self.arrow_stride)
        require("predictor: ", "> 0", reload_period_s=self.reload_period_s, slop_s=self.slop_s,
                diagnostics_period_s=self.diagnostics_period_s, max_speed_mps=self.max_speed_mps)
        require("predictor: ", ">= 0", max_rate_hz=self.max_rate_hz, cpu_share=self.cpu_share,
                min_speed_mps=self.min_speed_mps, stall_s=self.stall_s)


@dataclass(frozen=True)
class LabelerSettings:
    """The labeler node (LiDAR + cameras + poses -> labelled windows -> replay buffer).

    Attributes:
        config_file: YAML with the shared sections ("" = built-in defaults); ``labels`` and ``replay`` come from it.
        buffer_path: replay buffer file ("" = the config's ``replay.path``).
        scene: name stored with every window (e.g. the vehicle or drive).
        num_threads: torch / OpenCV threads of the labelling worker.
        queue_seconds: input kept waiting for the worker, in seconds of LiDAR data; beyond it the oldest input is
            dropped and counted (the builder's own skip policy drops whole windows first).
        diagnostics_period_s: period of the DiagnosticArray [s].
        sensor_reliability: QoS of the LiDAR and camera subscriptions, ``reliable`` or ``best_effort``.
        stall_s: health is ERROR when sweeps have come in for this long without a labelled window (a window
            needs its future sweeps and camera frames: keep this well above the window's span; 0 = no watchdog).
        label_passes: a looping replay (time jumping back) is labelled this many passes, then input is dropped
            and counted (``inputs_after_last_pass``): the later passes' windows are in the buffer already, and the
            CPU goes to training (0 = label every pass; a live vehicle never loops).
    """

    config_file: str = ""
    buffer_path: str = ""
    scene: str = "live"
    num_threads: int = 1
    queue_seconds: float = 4.0
    diagnostics_period_s: float = 1.0
    sensor_reliability: str = "reliable"
    stall_s: float = 30.0
    label_passes: int = 0

    def __post_init__(self) -> None:
        require("labeler: ", ">= 1", num_threads=self.num_threads)
        require("labeler: ", ">= 0", stall_s=self.stall_s, label_passes=self.label_passes)
        require("labeler: ", "> 0", queue_seconds=self.queue_seconds, diagnostics_period_s=self.diagnostics_period_s)


@dataclass(frozen=True)
class TrainerSettings:
    """The trainer node (replay buffer -> incremental fine-tuning -> versioned checkpoints).

    Attributes:
        config_file: YAML with the shared sections ("" = built-in defaults); ``model``, ``loss``, ``train``,
            ``replay`` come from it.
        buffer_path: replay buffer file ("" = the config's ``replay.path``).
        checkpoint_dir: where the trainer's versioned checkpoints (the candidates) are written; it resumes from
            them.
        serving_dir: where the checkpoints that may be served are written, versioned (the predictor watches it;
            "" = ``checkpoint_dir``/serving): the starting weights, then every candidate that scores not worse than
            the serving one on held-back windows (the config's ``promotion`` section), or a rollback.
        init_checkpoint: start from these weights when ``checkpoint_dir`` holds no checkpoint yet; with one there,
            training resumes from its newest readable checkpoint (weights, optimiser, schedule and step count).
        from_scratch: with neither a checkpoint in ``checkpoint_dir`` nor ``init_checkpoint``, train a new model
            (otherwise that is an error: a fresh model would publish untrained motion).
        batch_size: windows per step (online batches are small; the config's ``train.batch_size`` is offline).
        min_windows: wait until the buffer holds this many windows.
        checkpoint_period_s: write a checkpoint at most this often, when steps were taken [s].
        max_steps_per_s: throttle training so it leaves CPU to the other nodes (0 = as fast as it goes).
        num_threads: torch threads of the training worker.
        freeze_norm_stats: keep the BatchNorm statistics of the starting checkpoint (``train.freeze_norm_stats``).
        diagnostics_period_s: period of the DiagnosticArray [s].
    """

    config_file: str = ""
    buffer_path: str = ""
    checkpoint_dir: str = "runs/online/checkpoints"
    serving_dir: str = ""
    init_checkpoint: str = ""
    from_scratch: bool = False
    batch_size: int = 2
    min_windows: int = 2
    checkpoint_period_s: float = 20.0
    max_steps_per_s: float = 0.0
    num_threads: int = 1
    freeze_norm_stats: bool = True
    diagnostics_period_s: float = 1.0

    def __post_init__(self) -> None:
        require("trainer: ", ">= 1", batch_size=self.batch_size, min_windows=self.min_windows,
                num_threads=self.num_threads)
        require("trainer: ", "> 0", checkpoint_period_s=self.checkpoint_period_s,
                diagnostics_period_s=self.diagnostics_period_s)
        require("trainer: ", ">= 0", max_steps_per_s=self.max_steps_per_s)


@dataclass(frozen=True)
class PlayerSettings:
    """The bag player node (a bag's messages at their recorded timing, with /clock).

    Attributes:
        bag: the bag directory to play (required).
        rate: playback speed factor (1 = the recorded timing).
        start_offset: start this far into the bag [s].
        loop: play again from the start offset whenever the bag ends.
        passes: with ``loop``, stop after this many passes (0 = until stopped).
        duration: play this much bag time from the start offset [s] (0 = to the end; ``ros2 bag play
            --playback-duration``).
        clock_hz: rate of /clock [Hz] (0 = no /clock).
        topics: the topics to play (empty = every recorded topic).
        delay_s: wait up to this long for every topic to have a subscriber before playing [s] (``ros2 bag play
            --delay``): a message published before its subscriber is matched is lost to it.
    """

    bag: str = ""
    rate: float = 1.0
    start_offset: float = 0.0
    loop: bool = False
    passes: int = 0
    duration: float = 0.0
    clock_hz: float = 100.0
    topics: tuple[str, ...] = ()
    delay_s: float = 1.0

    def __post_init__(self) -> None:
        if not self.bag:
            raise ValueError("bag player: parameter 'bag' (the bag directory) is required")
        if not (math.isfinite(self.rate) and self.rate > 0):
            raise ValueError(f"bag player: rate must be a finite factor > 0, got {self.rate}")
        if self.passes < 0:
            raise ValueError(f"bag player: passes must be >= 0 (0 = loop until stopped), got {self.passes}")
        if not (math.isfinite(self.start_offset) and self.start_offset >= 0):
            raise ValueError(f"bag player: start offset must be >= 0 s, got {self.start_offset}")
        if not self.duration >= 0:
            raise ValueError(f"bag player: duration must be >= 0 s (0 = to the end), got {self.duration}")
        require("bag player: ", ">= 0", clock_hz=self.clock_hz, delay_s=self.delay_s)


@dataclass(frozen=True)
class RecorderSettings:
    """The recorder node (topics -> an MCAP bag, raw CDR as received).

    Attributes:
        out: the bag directory to write (required; must not exist yet).
        topics: topics to record: ``name:type`` is subscribed at once, a bare name once it appears on the graph.
    """

    out: str = ""
    topics: tuple[str, ...] = ("/diagnostics",)

    def __post_init__(self) -> None:
        if not self.out:
            raise ValueError("recorder: parameter 'out' (the bag directory to write) is required")
