"""rclpy-side plumbing shared by the nodes: message classes by type name, QoS profiles, the node main loop and the
validated conversion of incoming sweeps."""

from __future__ import annotations

import importlib
import sys

import rclpy
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from selfsup_motion_ros.adapters.pointcloud2 import pointcloud2_to_sweep
from selfsup_motion_ros.core.allocator import reuse_freed_memory
from selfsup_motion_ros.core.health import RateLimitedWarnings
from selfsup_motion_ros.core.types import Sweep
from selfsup_motion_ros.data.playback import RecordedTopic
from selfsup_motion_ros.nodes.settings import SENSOR_RELIABILITY
from selfsup_motion_ros.ros_env import use_sensor_transport_profile




def sensor_qos(reliability: str) -> QoSProfile:
    """QoS of the LiDAR and camera subscriptions. ``best_effort`` (the nodes' default) is compatible with every
    publisher: LiDAR and camera drivers publish best effort (SensorDataQoS), which a ``reliable`` subscription does not
    hear at all. Best effort loses no sweep on one machine when the transport can carry a whole sweep at once
    (config/fastdds/sensor_transport.xml, which the launcher and scripts/env.sh set; bench/bench_sensor_transport.py
    measures it). The depth, 1 s of a 20 Hz LiDAR, rides out stalls of the executor: on a loaded 2-core machine a
    depth of 10 lost 4 and 11 of 40 real-size sweeps in 2 of 6 runs of the predictor's DDS test, 20 at most one in
    each of 8."""
    if reliability not in SENSOR_RELIABILITY:
        raise ValueError(f"sensor reliability must be one of {SENSOR_RELIABILITY}, got {reliability!r}")
    policy = ReliabilityPolicy.RELIABLE if reliability == "reliable" else ReliabilityPolicy.BEST_EFFORT
    return QoSProfile(depth=20, reliability=policy)

# /tf carries many small messages (one per sensor stamp); /tf_static is latched, as every TF listener expects.
TF_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
TF_STATIC_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


def message_class(msgtype: str) -> type:
    """The rclpy message class of a ROS type name such as ``sensor_msgs/msg/PointCloud2``."""
    parts = msgtype.split("/")
    if len(parts) != 3 or parts[1] != "msg":
        raise ValueError(f"not a ROS message type name (pkg/msg/Name): {msgtype!r}")
    package, _, name = parts
    try:
        return getattr(importlib.import_module(f"{package}.msg"), name)
    except (ImportError, AttributeError) as err:
        raise ValueError(f"message type {msgtype!r} is not available to rclpy here ({err}); is ros_ws built and "
                         f"sourced (scripts/env.sh)?") from err


_MIN_REPLAY_DEPTH = 50


def qos_of(topic: RecordedTopic) -> QoSProfile:
    """The QoS to replay a recorded topic with (latched topics stay transient local)."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        # Recorders often note a depth of 10: at /tf's ~90 Hz that is 0.1 s, too short to ride out a busy machine.
        depth=max(topic.depth, _MIN_REPLAY_DEPTH),
        reliability=ReliabilityPolicy.RELIABLE if topic.reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if topic.transient_local else DurabilityPolicy.VOLATILE,
    )


def exit_on_help(node: str, args: list[str]) -> None:
    """``NODE --help`` (before any ``--ros-args``): print the node's topics and parameters and exit 0."""
    from selfsup_motion_ros.nodes.params import node_help, settings_of

    own = args[1:args.index("--ros-args")] if "--ros-args" in args else args[1:]
    if "-h" in own or "--help" in own:
        print(node_help(node, settings_of(node)), end="")
        raise SystemExit(0)


def spin_node(make_node, args: list[str] | None, *, name: str) -> None:
    """The ``main`` of every node process (``name``: its executable, for ``--help``): init rclpy (its signal handlers turn Ctrl-C / SIGINT into a shutdown),
    build the node, spin an explicit executor until shutdown, then let the node clean up (``destroy_node``).

    A node that cannot start (a bad parameter, a missing file) exits with status 2 and one line on stderr; with
    ``--ros-args --log-level debug`` the traceback is shown as well."""
    args = sys.argv if args is None else args
    exit_on_help(name, args)
    use_sensor_transport_profile()  # also under `ros2 run` and `python -m`, which do not source scripts/env.sh
    reuse_freed_memory()  # each prediction reuses its tensors' memory (core/allocator.py)
    rclpy.init(args=args)
    node = None
    try:
        try:
            node = make_node()
        except (ValueError, FileNotFoundError) as err:
            if _debug_logging(args):
                raise
            print(f"{getattr(make_node, '__name__', 'node')}: error: {err}", file=sys.stderr)
            raise SystemExit(2) from None
        # One executor thread: every node's callbacks only convert and queue (the heavy work has its own threads),
        # and rclpy's MultiThreadedExecutor spins a core at 100 % (holding the GIL from those threads) while a ready
        # callback waits for its busy callback group; with two threads the predictor also fell behind /tf.
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass  # Ctrl-C / SIGINT is how a node stops; it cleans up below
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


def _debug_logging(args: list[str]) -> bool:
    """True when the ROS arguments set the log level to debug (``--log-level debug`` or ``NAME:=debug``)."""
    return any(a == "--log-level" and i + 1 < len(args) and args[i + 1].lower().endswith("debug")
               for i, a in enumerate(args))


def sweep_or_reject(msg, rejects: RateLimitedWarnings) -> Sweep | None:
    """The sweep of a PointCloud2, or None after counting why it was dropped (malformed, or no valid point)."""
    try:
        sweep = pointcloud2_to_sweep(msg)
    except ValueError as err:
        rejects.reject("malformed_pointcloud2", str(err))
        return None
    if len(sweep.points) == 0:
        rejects.reject("empty_sweep", f"sweep at {sweep.stamp_ns} ns has no valid points")
        return None
    return sweep


def publish_health(node, health, *, period_s: float, callback_group=None) -> None:
    """Publish ``health()`` (a ``NodeHealth``) as diagnostic_msgs/DiagnosticArray on /diagnostics every ``period_s``.

    /diagnostics stays absolute (one aggregator hears every node); a namespaced node's status name starts with its
    namespace (``car1/selfsup_motion/predictor``), so that two systems on one graph are told apart."""
    import dataclasses

    from diagnostic_msgs.msg import DiagnosticArray

    from selfsup_motion_ros.adapters.diagnostics import health_to_diagnostic_array
    from selfsup_motion_ros.adapters.msg_types import rclpy_message_types

    types = rclpy_message_types()
    publisher = node.create_publisher(DiagnosticArray, "/diagnostics", 10)
    namespace = node.get_namespace().strip("/")

    def tick() -> None:
        status = health()
        if namespace:
            status = dataclasses.replace(status, name=f"{namespace}/{status.name}")
        publisher.publish(health_to_diagnostic_array([status], stamp_ns=node.get_clock().now().nanoseconds,
                                                     types=types))

    node.create_timer(period_s, tick, callback_group=callback_group or MutuallyExclusiveCallbackGroup())
