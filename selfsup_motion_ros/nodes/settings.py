"""Settings of the online nodes: plain dataclasses (no rclpy), declared as ROS parameters by ``nodes.params``.

Shared sections (topics, grid, model, labels, loss, replay buffer) come from the YAML named by ``config_file``. A
field's ``setting`` bounds are checked here and become its parameter's range; ``live`` settings may be set while the
node runs (validated by the same bounds), every other one is read at start.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from selfsup_motion_ros.core.checks import check_settings, setting
from selfsup_motion_ros.inference import PRECISIONS, RUNTIMES, InferenceSettings

SENSOR_RELIABILITY = ("best_effort", "reliable")


@dataclass(frozen=True)
class Topic:
    """One input or output of a node, for its table (docs/parameters.md and ``--help``).

    Attributes:
        direction: ``in`` (subscribed) or ``out`` (published).
        name: the default name; relative names resolve in the node's namespace; ``CAMERA`` stands for each camera.
        type: the ROS message type.
        set_by: where the name comes from (a config key or a parameter).
        description: what travels on it, with units and frames.
    """

    direction: str
    name: str
    type: str
    set_by: str
    description: str


_DIAGNOSTICS = Topic("out", "/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", "-",
                     "health: level, message, rates, counts, latencies (every `diagnostics_period_s`)")
_TF = Topic("in", "tf", "tf2_msgs/msg/TFMessage", "config `topics.tf`",
            "ego poses `map` -> `base_link` (`topics.map_frame`, `topics.base_frame`) at the sensor stamps")
_TF_STATIC = Topic("in", "tf_static", "tf2_msgs/msg/TFMessage", "config `topics.tf_static`",
                   "sensor mounts (`base_link` -> LiDAR and camera frames), transient local")
_LIDAR = Topic("in", "lidar_top", "sensor_msgs/msg/PointCloud2", "config `topics.lidar`",
               "LiDAR sweeps (x, y, z [m], intensity float32), best effort by default (`sensor_reliability`)")


@dataclass(frozen=True)
class PredictorSettings:
    """The predictor node (LiDAR + poses -> BEV motion).

    Attributes:
        config_file: YAML with the shared sections ("" = built-in defaults).
        checkpoint: a checkpoint file, or a directory whose newest checkpoint is used and watched for new versions.
        reload_period_s: how often the checkpoint directory is checked for a newer version [s].
        num_threads: torch intra-op threads (the three nodes share the machine's cores).
        runtime / precision / fold_bn / channels_last / calibration_sweeps: the inference path
            (``inference.InferenceSettings``):
            ``torch``, ``onnxruntime`` or ``auto`` (torch until the first input is assembled from real sweeps;
            then each path that runs the precision, torch contiguous / channels-last and ONNX Runtime, is timed
            on that input and the fastest kept, ``channels_last`` included: diagnostics ``runtime``,
            ``channels_last``, ``runtime_measured_ms``); ``fp32``, ``bf16`` or ``int8`` (onnxruntime, or auto, which
            then is onnxruntime: fp32 until the inputs of the first ``calibration_sweeps`` real sweeps are
            assembled, then the network quantised and calibrated on them, and every hot-reloaded checkpoint
            quantised on the same sweeps; diagnostics ``precision``).
        slop_s: largest gap between an input offset and the sweep used for it [s].
        max_rate_hz: at most this many predictions per second on average (0 = every sweep it can keep up with;
            a token bucket, ``core.rate_budget``, so sweeps arriving at about the rate all pass despite jitter).
        cpu_share: with > 0, also at most as many predictions per second as keep this share of one core busy at the
            worker's measured compute time (the rate follows the model's own latency on this machine; diagnostics
            ``rate_limit_hz``); 0 = no such limit.
        output_prefix: namespace of the output topics (relative: under the node's namespace).
        view_horizon_s: horizon shown by the speed / moving grids, arrows and flow image [s].
        max_speed_mps: speed at 100 in the speed grid and full saturation in the flow image.
        min_speed_mps: speed above which a cell counts as moving.
        arrow_stride: one arrow per this many cells along each axis.
        diagnostics_period_s: period of the DiagnosticArray [s].
        sensor_reliability: reliability of the LiDAR subscription: ``best_effort`` hears every publisher, the
            best-effort drivers (SensorDataQoS) and reliable ones alike; ``reliable`` hears only reliable ones
            (``nodes.ros_types.sensor_qos``).
        stall_s: health is ERROR when sweeps have come in for this long without a prediction (0 = no watchdog).
    """

    TOPICS: ClassVar[tuple[Topic, ...]] = (
        _LIDAR, _TF, _TF_STATIC,
        Topic("out", "motion/bev_flow", "selfsup_motion_msgs/msg/BevFlowGrid", "parameter `output_prefix`",
              "displacement [m] of every cell over each horizon in `base_link` at the sweep's stamp, ego motion "
              "removed (BevFlowGrid.msg)"),
        Topic("out", "motion/speed", "nav_msgs/msg/OccupancyGrid", "parameter `output_prefix`",
              "speed at `view_horizon_s`, 0-100 for 0-`max_speed_mps`, -1 where no point"),
        Topic("out", "motion/moving", "nav_msgs/msg/OccupancyGrid", "parameter `output_prefix`",
              "100 where faster than `min_speed_mps`, 0 where slower, -1 where no point"),
        Topic("out", "motion/arrows", "visualization_msgs/msg/MarkerArray", "parameter `output_prefix`",
              "a LINE_LIST: per moving block of `arrow_stride` cells, a segment from its centre to where it is after "
              "`view_horizon_s`"),
        Topic("out", "motion/flow_image", "sensor_msgs/msg/Image", "parameter `output_prefix`",
              "the BEV flow at `view_horizon_s`, colour-coded (direction as hue, speed up to `max_speed_mps` as "
              "saturation), rgb8, row 0 at the far +y edge"),
        _DIAGNOSTICS)

    config_file: str = ""
    checkpoint: str = ""
    reload_period_s: float = setting(2.0, above=0)
    num_threads: int = setting(1, at_least=1)
    runtime: str = setting("torch", choices=(*RUNTIMES, "auto"))
    precision: str = setting("fp32", choices=PRECISIONS)
    calibration_sweeps: int = setting(8, at_least=1)
    fold_bn: bool = True
    channels_last: bool = False
    slop_s: float = setting(0.03, above=0)
    max_rate_hz: float = setting(0.0, at_least=0, live=True)
    cpu_share: float = setting(0.0, at_least=0, live=True)
    output_prefix: str = "motion"
    view_horizon_s: float = setting(1.0, above=0)
    max_speed_mps: float = setting(20.0, above=0, live=True)
    min_speed_mps: float = setting(0.5, at_least=0, live=True)
    arrow_stride: int = setting(4, at_least=1, live=True)
    diagnostics_period_s: float = setting(1.0, above=0)
    sensor_reliability: str = setting("best_effort", choices=SENSOR_RELIABILITY)
    stall_s: float = setting(10.0, at_least=0)

    def __post_init__(self) -> None:
        if not self.checkpoint:
            raise ValueError("predictor: parameter 'checkpoint' (a checkpoint file or directory) is required")
        check_settings(self, "predictor: ")
        try:  # the inference path's own rules (runtime, precision and what goes together)
            self.inference_settings()
        except ValueError as err:
            raise ValueError(f"predictor: {err}") from None

    def inference_settings(self) -> InferenceSettings:
        """The inference path these settings name; with ``runtime: auto`` torch until ``fastest_runtime`` chose
        (int8 runs in onnxruntime only, so there auto is onnxruntime)."""
        runtime = self.runtime
        if runtime == "auto":
            runtime = "onnxruntime" if self.precision == "int8" else "torch"
        return InferenceSettings(runtime=runtime, precision=self.precision, fold_bn=self.fold_bn,
                                 channels_last=self.channels_last, num_threads=self.num_threads)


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
        sensor_reliability: reliability of the LiDAR and camera subscriptions, ``best_effort`` (hears every
            publisher) or ``reliable`` (hears only reliable ones).
        stall_s: health is ERROR when sweeps have come in for this long without a labelled window (a window
            needs its future sweeps and camera frames: keep this well above the window's span; 0 = no watchdog).
        label_passes: a looping replay (time jumping back) is labelled this many passes, then input is dropped
            and counted (``inputs_after_last_pass``): the later passes' windows are in the buffer already, and the
            CPU goes to training (0 = label every pass; a live vehicle never loops).
    """

    TOPICS: ClassVar[tuple[Topic, ...]] = (
        _LIDAR,
        Topic("in", "CAMERA/image_rect_compressed", "sensor_msgs/msg/CompressedImage", "config "
              "`topics.cameras[].image_topic`", "camera frames (`image_transport: raw`: sensor_msgs/msg/Image), best "
              "effort by default"),
        Topic("in", "CAMERA/camera_info", "sensor_msgs/msg/CameraInfo", "config `topics.cameras[].info_topic`",
              "intrinsics K, distortion D, size"),
        _TF, _TF_STATIC, _DIAGNOSTICS)

    config_file: str = ""
    buffer_path: str = ""
    scene: str = "live"
    num_threads: int = setting(1, at_least=1)
    queue_seconds: float = setting(4.0, above=0, live=True)
    diagnostics_period_s: float = setting(1.0, above=0)
    sensor_reliability: str = setting("best_effort", choices=SENSOR_RELIABILITY)
    stall_s: float = setting(30.0, at_least=0)
    label_passes: int = setting(0, at_least=0, live=True)

    def __post_init__(self) -> None:
        check_settings(self, "labeler: ")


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
        lr: fine-tuning learning rate (0 = the config's ``train.lr``, which starts training from scratch): a trained
            checkpoint ends its offline schedule far below where it started, and fine-tuned at the start rate on
            small batches it leaves its minimum.
        anchor_decay: pull of every weight back to the starting checkpoint's after each step, per unit learning
            rate (0 = the config's ``train.anchor_decay``; ``training/config.py``): what one scene's windows move is
            held near the weights that know the old rig (docs/online.md, "The anchor, the judged terms and the
            forgetting check").
        registration_scale: factor on the config's ``loss.registration_weight`` while fine-tuning: in town, the
            cluster registrations of one scene's windows, fitted again and again, pull its objects off their
            motion; on a motorway they carry the fast motion the clipped Chamfer cannot follow (docs/online.md).
        state_scale: factor on the config's ``loss.state_weight`` while fine-tuning (0 = the checkpoint's
            motion-state head stays as it is; a new model needs it trained): its pseudo states mark as moving only
            what a registration found moving, which one scene's few clusters give too rarely.
        min_windows: wait until the buffer holds this many windows.
        checkpoint_period_s: write a checkpoint (and review it) when steps were taken and this long has passed
            since the last one's review ended [s].
        max_steps_per_s: throttle training so it leaves CPU to the other nodes (0 = as fast as it goes).
        num_threads: torch threads of the training worker.
        freeze_norm_stats: keep the BatchNorm statistics of the starting checkpoint (``train.freeze_norm_stats``).
        diagnostics_period_s: period of the DiagnosticArray [s].
    """

    TOPICS: ClassVar[tuple[Topic, ...]] = (_DIAGNOSTICS,)  # its input is the replay buffer file, its output checkpoints

    config_file: str = ""
    buffer_path: str = ""
    checkpoint_dir: str = "runs/online/checkpoints"
    serving_dir: str = ""
    init_checkpoint: str = ""
    from_scratch: bool = False
    batch_size: int = setting(2, at_least=1)
    lr: float = setting(0.0, at_least=0)
    anchor_decay: float = setting(0.0, at_least=0)
    registration_scale: float = setting(1.0, at_least=0)
    state_scale: float = setting(1.0, at_least=0)
    min_windows: int = setting(2, at_least=1, live=True)
    checkpoint_period_s: float = setting(20.0, above=0, live=True)
    max_steps_per_s: float = setting(0.0, at_least=0, live=True)
    num_threads: int = setting(1, at_least=1)
    freeze_norm_stats: bool = True
    diagnostics_period_s: float = setting(1.0, above=0)

    def __post_init__(self) -> None:
        check_settings(self, "trainer: ")


@dataclass(frozen=True)
class PlayerSettings:
    """The bag player node (a bag's messages at their recorded timing, with /clock), each topic published relative
    to the player's namespace (the recorded ``/lidar_top`` is ``/car1/lidar_top`` under ``-r __ns:=/car1``).

    Attributes:
        bag: the bag directory to play (required).
        rate: playback speed factor (1 = the recorded timing).
        start_offset: start this far into the bag [s].
        loop: play again from the start offset whenever the bag ends.
        passes: with ``loop``, stop after this many passes (0 = until stopped).
        duration: play this much bag time from the start offset [s] (0 = to the end; ``ros2 bag play
            --playback-duration``).
        clock_hz: rate of /clock [Hz] (0 = no /clock).
        topics: the recorded topics to play (empty = every recorded topic).
        delay_s: wait up to this long for every topic to have a subscriber before playing [s] (``ros2 bag play
            --delay``): a message published before its subscriber is matched is lost to it.
    """

    TOPICS: ClassVar[tuple[Topic, ...]] = (
        Topic("out", "TOPIC", "as recorded", "the bag (parameter `topics`)",
              "every recorded topic (or those of `topics`), relative to the player's namespace, QoS as recorded"),
        Topic("out", "clock", "rosgraph_msgs/msg/Clock", "-", "bag time at `clock_hz` (0 = none)"))

    bag: str = ""
    rate: float = setting(1.0, above=0)
    start_offset: float = setting(0.0, at_least=0)
    loop: bool = False
    passes: int = setting(0, at_least=0)
    duration: float = setting(0.0, at_least=0)
    clock_hz: float = setting(100.0, at_least=0)
    topics: tuple[str, ...] = ()
    delay_s: float = setting(1.0, at_least=0)

    def __post_init__(self) -> None:
        if not self.bag:
            raise ValueError("bag player: parameter 'bag' (the bag directory) is required")
        check_settings(self, "bag player: ")


@dataclass(frozen=True)
class RecorderSettings:
    """The recorder node (topics -> an MCAP bag, raw CDR as received).

    Attributes:
        out: the bag directory to write (required; must not exist yet).
        topics: topics to record (relative names in the recorder's namespace; the bag gets the resolved names):
            ``name:type`` is subscribed at once, a bare name once it appears on the graph.
    """

    TOPICS: ClassVar[tuple[Topic, ...]] = (
        Topic("in", "/diagnostics", "as found on the graph", "parameter `topics`", "every topic of `topics`"),)

    out: str = ""
    topics: tuple[str, ...] = ("/diagnostics",)

    def __post_init__(self) -> None:
        if not self.out:
            raise ValueError("recorder: parameter 'out' (the bag directory to write) is required")
