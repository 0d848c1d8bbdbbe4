"""Predictor node: LiDAR sweeps + poses in, BEV motion out. The part of the system a vehicle deploys alone.

Callbacks only convert and buffer (cheap, never blocking); one worker thread predicts on the newest posed sweep, so
the node never works on stale sweeps and its subscriptions keep up. A timer hot-reloads newer checkpoints; the swap
is one reference assignment between two predictions.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from pathlib import Path

import numpy as np
from nav_msgs.msg import OccupancyGrid
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image, PointCloud2
from visualization_msgs.msg import MarkerArray

from selfsup_motion_msgs.msg import BevFlowGrid
from selfsup_motion_ros.adapters.bev_motion import motion_outputs
from selfsup_motion_ros.adapters.msg_types import rclpy_message_types
from selfsup_motion_ros.core.health import OK, WARN, LatencyStats, RateMeter
from selfsup_motion_ros.core.pose_buffer import (ConnectivityError, ExtrapolationError, StampedTransform,
                                                 TransformLookupError)
from selfsup_motion_ros.core.pose_gate import PoseGate
from selfsup_motion_ros.core.rate_budget import RateBudget
from selfsup_motion_ros.core.sweep_history import InputAssembler, SweepOrderError
from selfsup_motion_ros.core.types import NS_PER_S, Sweep
from selfsup_motion_ros.inference import MotionPredictor, fastest_runtime, path_name, warm_up_frames
from selfsup_motion_ros.nodes.ros_types import sensor_qos, sweep_or_reject
from selfsup_motion_ros.nodes.settings import PredictorSettings
from selfsup_motion_ros.nodes.worker_node import WorkerNode
from selfsup_motion_ros.training.checkpoint import CheckpointError, latest_checkpoint, list_checkpoints

OUTPUT_QOS = QoSProfile(depth=2, reliability=ReliabilityPolicy.RELIABLE)
# rclpy's executor takes one message per subscription per turn, so under load /tf (~90 Hz) falls behind the sweeps
# (10-20 Hz) that wait for it; a short queue drops the stale samples instead (poses interpolate between the rest).
LIVE_TF_QOS = QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE)
POSE_WAIT_S = 1.0  # data time a sweep waits for /tf to reach its stamp [s]
_MAX_WAITING = 20  # sweeps that may wait for their pose at once (1 s at 20 Hz), even if time stops


def rate_limit_hz(*, max_rate_hz: float, cpu_share: float, compute_s: float) -> float:
    """Predictions per second allowed: at most ``max_rate_hz`` (0 = no cap) and, with ``cpu_share`` > 0, at most
    the rate at which predictions of ``compute_s`` seconds (the worker's measured median; NaN before the first)
    keep that share of one core busy. 0 = no limit."""
    limits = [max_rate_hz] if max_rate_hz > 0 else []
    if cpu_share > 0 and compute_s == compute_s:  # NaN: nothing measured yet
        limits.append(cpu_share / max(compute_s, 1e-3))
    return min(limits) if limits else 0.0


class PredictorNode(WorkerNode):
    """Subscribes the LiDAR topic and TF; publishes BevFlowGrid, speed / moving OccupancyGrids, arrows, a flow
    image and diagnostics under ``output_prefix``, in base_link at each input sweep's stamp."""

    NAME = "predictor"
    SETTINGS = PredictorSettings
    JOIN_TIMEOUT_S = 5.0

    def setup(self) -> None:
        s = self.settings
        self._inference = s.inference_settings()
        # int8 serves fp32 until it has its calibration sweeps (the inputs of the first real ones).
        self._calibration: list[list[np.ndarray]] = []
        self.runtime_measured_ms: dict[str, float] = {}
        self.checkpoint_fallbacks: list[str] = []
        self._loader: threading.Thread | None = None
        self._types = rclpy_message_types()
        self._lock = threading.Lock()          # guards the gate, the assembler and the pending slots
        self._ready = None                     # newest posed sweep waiting for the worker
        self._ready_since = 0.0                # wall time it was posed
        self._received: dict[int, float] = {}  # sweep stamp -> wall time it arrived, for latency
        self._rate_budget = RateBudget()     # the rate limit, jitter-proof (core/rate_budget.py)
        self.latency = LatencyStats()  # sweep arrival -> outputs published (pose wait and worker queue included)
        self.compute = LatencyStats()  # prediction + output messages on the worker alone
        self.tf_lag = LatencyStats()  # at a sweep's arrival: its stamp - the newest ego pose's stamp
        self.pose_wait = LatencyStats()  # sweep arrival -> its pose known (waiting for /tf), predicted sweeps only
        self.sweep_rate, self.output_rate = RateMeter(), RateMeter()
        self.counts = {"sweeps": 0, "predictions": 0, "superseded": 0, "rate_limited": 0, "history_short": 0,
                       "reloads": 0}

        topics = self.config.topics
        self._lidar = self.create_subscription(PointCloud2, topics.lidar, self._on_sweep,
                                               sensor_qos(s.sensor_reliability))
        self.subscribe_tf(self._on_tf, qos=LIVE_TF_QOS)
        prefix = s.output_prefix.rstrip("/")
        outputs = {"bev_flow": BevFlowGrid, "speed": OccupancyGrid, "moving": OccupancyGrid, "arrows": MarkerArray,
                   "flow_image": Image}
        self._output_publishers = {name: self.create_publisher(kind, f"{prefix}/{name}", OUTPUT_QOS)
                                   for name, kind in outputs.items()}
        self.create_timer(s.reload_period_s, self._maybe_reload)

    def prepare(self) -> None:
        """Load the first model and the input assembly it needs."""
        topics = self.config.topics
        self._loaded, self._predictor = self._first_model()
        self._assembler = InputAssembler(offsets_s=self._predictor.input_offsets_s, map_frame=topics.map_frame,
                                         base_frame=topics.base_frame, slop_s=self.settings.slop_s)
        self._gate = PoseGate(self._assembler.poses, target_frame=topics.map_frame, source_frame=topics.base_frame,
                              release=lambda _, sweep: self._posed(sweep), wait_s=POSE_WAIT_S,
                              capacity=_MAX_WAITING, on_time_jump=self._assembler.time_jump)

    def ready_message(self) -> str:
        return (f"predicting with {self._predictor.checkpoint_id} on {self._lidar.topic_name} into "
                f"{self._output_publishers['bev_flow'].topic_name}")

    # -- model -------------------------------------------------------------------------------------------------
    def _first_model(self) -> tuple[Path, MotionPredictor]:
        """The checkpoint to start with: the file named, or the newest readable one of the directory (a damaged
        newest file, e.g. truncated by a crash, falls back to the previous version and is reported)."""
        path = Path(self.settings.checkpoint)
        candidates = [p for _, p in reversed(list_checkpoints(path))] if path.is_dir() else [path]
        if not candidates or not candidates[0].is_file():
            raise ValueError(f"predictor: no checkpoint at {path}")
        for candidate in candidates:
            try:
                return candidate, self._load(candidate)
            except CheckpointError as err:
                self.checkpoint_fallbacks.append(str(err))
                self.get_logger().warning(f"skipping an unreadable checkpoint: {err}")
        raise ValueError(f"predictor: none of the checkpoints at {path} is readable: {self.checkpoint_fallbacks[0]}")

    def _load(self, path: Path) -> MotionPredictor:
        """Load a checkpoint and run it once: the first call of a fresh model is several times slower (lazy
        initialisation of torch's kernels), which must not hit the first real sweep or a hot reload. A model whose
        warm-up prediction is not finite is refused (ValueError)."""
        settings = self._inference if self._calibrated else dataclasses.replace(self._inference, precision="fp32")
        predictor = MotionPredictor.from_checkpoint(path, settings=settings, calibration=self._calibration)
        motion = predictor.predict(warm_up_frames(predictor.config), stamp_ns=0, frame_id="base_link")
        if not np.isfinite(motion.displacement).all():
            raise ValueError(f"{path}: the model predicts non-finite motion; not served")
        return predictor

    def _maybe_reload(self) -> None:
        """Timer: start loading a newer checkpoint on its own thread (loading and warming a model takes ~1 s, which
        must not stall the executor's /tf and sweep callbacks)."""
        if self.stopping.is_set() or not Path(self.settings.checkpoint).is_dir() or \
                self._loader is not None and self._loader.is_alive():
            return
        newest = latest_checkpoint(self.settings.checkpoint)
        if newest is None or newest == self._loaded:
            return
        self._loader = threading.Thread(target=self._reload, args=(newest,), name="predictor-loader", daemon=True)
        self._loader.start()

    def _reload(self, path: Path) -> None:
        try:
            predictor = self._load(path)
        except (ValueError, OSError) as err:  # a damaged file or a model gone bad: keep the current model
            reason = "checkpoint_unreadable" if isinstance(err, (CheckpointError, OSError)) else "checkpoint_refused"
            self.rejects.reject(reason, f"{path}: {err}")
            self._loaded = path  # not retried until a newer one appears
            return
        self._loaded, self._predictor = path, predictor  # the worker picks it up at its next prediction
        self.counts["reloads"] += 1
        self.get_logger().info(f"hot-reloaded {predictor.checkpoint_id}")

    # -- inputs ------------------------------------------------------------------------------------------------
    def _on_tf(self, transforms: list[StampedTransform], static: bool) -> None:
        with self._lock:
            try:
                self._gate.add_transforms(transforms, static=static)
            except ValueError as err:
                self.rejects.reject("inconsistent_tf", str(err))
                return
            self._gate.release()

    def _on_sweep(self, msg: PointCloud2) -> None:
        arrived = time.monotonic()
        sweep = sweep_or_reject(msg, self.rejects)
        if sweep is None:
            return
        self.sweep_rate.tick()
        self.counts["sweeps"] += 1
        self.worker.input_arrived()
        with self._lock:
            try:  # how far /tf is behind the sweeps, in their own time
                topics = self.config.topics
                newest = self._assembler.poses.time_range(topics.map_frame, topics.base_frame)[1]
                self.tf_lag.add(max(sweep.stamp_ns - newest, 0) / NS_PER_S)
            except ValueError:
                pass  # no /tf yet
            self._received[sweep.stamp_ns] = arrived
            self._gate.add("sweep", sweep, sweep.stamp_ns, frame_id=sweep.frame_id)
            self._gate.release()

    def _posed(self, sweep: Sweep) -> None:
        """The gate released a sweep (caller holds the lock): its pose is known, or it waited ``POSE_WAIT_S`` in
        vain (dropped and counted). The newest posed one goes to the worker."""
        try:
            posed = self._assembler.add_sweep(sweep)
        except (ExtrapolationError, ConnectivityError) as err:
            self.rejects.reject("pose_missing", f"sweep at {sweep.stamp_ns} ns: {err}")
            return
        except TransformLookupError as err:
            self.rejects.reject("pose_unavailable", str(err))
            return
        except SweepOrderError as err:
            self.rejects.reject("sweep_out_of_order", str(err))
            return
        if self._ready is not None:
            self.counts["superseded"] += 1
        self._ready, self._ready_since = posed, time.monotonic()
        self.wake.set()

    # -- work --------------------------------------------------------------------------------------------------
    def work(self) -> None:
        while not self.stopping.is_set():
            if not self.wake.wait(timeout=0.2):
                continue
            rate = self._rate_limit_hz()
            with self._lock:
                self.wake.clear()
                posed, self._ready, posed_at = self._ready, None, self._ready_since
                if posed is None:
                    continue
                arrived = self._received.pop(posed.sweep.stamp_ns, None)
                for stamp in [t for t in self._received if t < posed.sweep.stamp_ns]:
                    del self._received[stamp]
                if not self._rate_budget.allow(time.monotonic(), rate):
                    self.counts["rate_limited"] += 1
                    continue  # before assembling its input: a skipped sweep costs nothing
                try:
                    frames = self._assembler.frames(posed)
                except (ExtrapolationError, ConnectivityError) as err:
                    # A time jump (a looping bag) cleared the poses between posing this sweep and now.
                    self.rejects.reject("pose_lost", f"sweep at {posed.sweep.stamp_ns} ns: {err}")
                    continue
            if frames is None:
                self.counts["history_short"] += 1
                continue
            if not self._calibrated:
                self._calibrate(frames)
            elif self.settings.runtime == "auto" and not self.runtime_measured_ms and \
                    self._inference.precision != "int8":
                self._choose_runtime(frames)
            started = time.monotonic()
            motion = self._predictor.predict(frames, stamp_ns=posed.sweep.stamp_ns,
                                             frame_id=self.config.topics.base_frame)
            self._publish(motion)
            self.worker.produced()
            done = time.monotonic()
            self.compute.add(done - started)
            if arrived is not None:
                self.latency.add(done - arrived)
                self.pose_wait.add(posed_at - arrived)

    @property
    def _calibrated(self) -> bool:
        """Whether the inference path can be served as named (int8 once it has its calibration sweeps)."""
        return self._inference.precision != "int8" or len(self._calibration) >= self.settings.calibration_sweeps

    def _calibrate(self, frames: list[np.ndarray]) -> None:
        """int8: keep the inputs of the first ``calibration_sweeps`` real sweeps; with the last, quantise the
        serving model on them (a few seconds, once, in the worker) and serve it from this prediction on."""
        self._calibration.append(frames)
        if not self._calibrated:
            return
        started = time.monotonic()
        serving = self._predictor
        quantised = serving.with_settings(self._inference, calibration=self._calibration)
        if self._predictor is serving:  # not replaced by a hot reload meanwhile (that one loads in int8 next time)
            self._predictor = quantised
        self.get_logger().info(f"int8: calibrated on {len(self._calibration)} sweeps in "
                               f"{time.monotonic() - started:.1f} s")

    def _choose_runtime(self, frames: list[np.ndarray]) -> None:
        """``runtime: auto``: time each runtime on the first real input (the rig's own sweeps: which runtime is
        faster depends on their size, and synthetic frames picked the slower one on a 64-beam rig), keep the
        fastest and serve it from the next prediction on. Runs once, in the worker, on the process's threads."""
        timed = self._predictor
        chosen, self.runtime_measured_ms = fastest_runtime(timed, frames=frames)
        self._inference = chosen.settings  # hot reloads load on the chosen runtime too
        if self._predictor is timed:  # not replaced by a hot reload meanwhile
            self._predictor = chosen
        points = sum(len(f) for f in frames)
        self.get_logger().info(f"runtime auto: {self.runtime_measured_ms} ms per prediction on the first input "
                               f"({points} points) -> {path_name(self._inference)}")

    def _rate_limit_hz(self) -> float:
        s = self.settings
        return rate_limit_hz(max_rate_hz=s.max_rate_hz, cpu_share=s.cpu_share, compute_s=self.compute.percentile(50))

    def _publish(self, motion) -> None:
        s = self.settings
        messages = motion_outputs(motion, self._types, horizon_s=s.view_horizon_s, max_speed_mps=s.max_speed_mps,
                                  min_speed_mps=s.min_speed_mps, arrow_stride=s.arrow_stride)
        for name, msg in messages.items():
            self._output_publishers[name].publish(msg)
        self.counts["predictions"] += 1
        self.output_rate.tick()

    def health_values(self) -> dict[str, str]:
        return {
            "model_version": self._predictor.checkpoint_id,
            "runtime": self._inference.runtime,
            "channels_last": str(self._inference.channels_last).lower(),
            "precision": self._predictor.settings.precision,
            **({f"runtime_measured_ms.{k}": f"{v:.1f}" for k, v in self.runtime_measured_ms.items()}),
            "sweep_rate_hz": f"{self.sweep_rate.rate_hz():.2f}",
            "output_rate_hz": f"{self.output_rate.rate_hz():.2f}",
            "rate_limit_hz": f"{self._rate_limit_hz():.2f}",
            "latency_p50_ms": f"{self.latency.percentile(50) * 1e3:.1f}",
            "latency_p95_ms": f"{self.latency.percentile(95) * 1e3:.1f}",
            "compute_p50_ms": f"{self.compute.percentile(50) * 1e3:.1f}",
            "compute_p95_ms": f"{self.compute.percentile(95) * 1e3:.1f}",
            "pose_wait_p50_ms": f"{self.pose_wait.percentile(50) * 1e3:.1f}",
            "pose_wait_p95_ms": f"{self.pose_wait.percentile(95) * 1e3:.1f}",
            "tf_lag_p50_ms": f"{self.tf_lag.percentile(50) * 1e3:.1f}",
            "tf_lag_p95_ms": f"{self.tf_lag.percentile(95) * 1e3:.1f}",
            "time_jumps": str(self._gate.time_jumps),
            "checkpoint_fallbacks": str(len(self.checkpoint_fallbacks)),
            **{k: str(v) for k, v in self.counts.items()},
        }

    def health_state(self) -> tuple[int, str | None]:
        return (WARN if self.checkpoint_fallbacks else OK), None

    def close(self) -> None:
        if self._loader is not None:  # a thread still in torch at interpreter exit aborts the process
            self._loader.join(timeout=30.0)


def main(args: list[str] | None = None) -> None:
    PredictorNode.main(args)


if __name__ == "__main__":
    main()
