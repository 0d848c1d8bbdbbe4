"""The skeleton of the labeler, trainer and predictor: settings as parameters, the typed config, /tf intake, one
supervised worker thread, diagnostics and an orderly shutdown.

"Callbacks convert and buffer, a worker thinks": a subclass subscribes what it needs in ``setup`` (its callbacks
only convert, validate and queue), does the rest in ``work`` (a loop until ``stopping`` is set, woken by ``wake``),
and says what its diagnostics hold in ``health_values`` and ``health_state``. torch's and OpenCV's thread pools
belong to the process, not to a node: ``main`` sets them (``set_thread_pools``) between building the nodes
(``start=False``) and starting them, so that in a single-process launch no node's constructor overrides another's.
"""

from __future__ import annotations

import threading
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable
from typing import Any, ClassVar

from rclpy.node import Node
from rclpy.qos import QoSProfile
from tf2_msgs.msg import TFMessage

from selfsup_motion_ros.adapters.transforms import tf_message_to_transforms
from selfsup_motion_ros.config import Config, load_config
from selfsup_motion_ros.core.health import ERROR, OK, WARN, NodeHealth, RateLimitedWarnings, SupervisedWorker
from selfsup_motion_ros.core.pose_buffer import StampedTransform
from selfsup_motion_ros.core.thread_pools import limit_thread_pools
from selfsup_motion_ros.nodes.params import declare_settings
from selfsup_motion_ros.nodes.ros_types import TF_QOS, TF_STATIC_QOS, publish_health, spin_node


class WorkerNode(Node, ABC):
    """A node whose heavy work runs on one supervised worker thread.

    Class attributes a subclass sets: ``NAME`` (node and executable name), ``SETTINGS`` (its settings dataclass, with
    ``config_file``, ``num_threads`` and ``diagnostics_period_s``), ``STALL_SETTING`` (the settings field of the
    worker's watchdog, or None) and ``JOIN_TIMEOUT_S`` (how long shutdown waits for the worker).

    Args:
        context, namespace: rclpy's.
        start: start the worker now (default); ``main`` passes False, sets the thread pools, then calls ``start``.
        **overrides: settings given in code (tests), checked like parameters.
    """

    NAME: ClassVar[str]
    SETTINGS: ClassVar[type]
    STALL_SETTING: ClassVar[str | None] = "stall_s"
    JOIN_TIMEOUT_S: ClassVar[float] = 30.0

    def __init__(self, *, context=None, namespace: str | None = None, start: bool = True, **overrides: Any) -> None:
        super().__init__(self.NAME, context=context, namespace=namespace)
        self.settings = declare_settings(self, self.SETTINGS, on_change=self._settings_changed, **overrides)
        self.config: Config = load_config(self.settings.config_file or None, overrides=self.config_overrides())
        self.rejects = RateLimitedWarnings(self.get_logger().warning)
        self.stopping = threading.Event()  # set once at shutdown
        self.wake = threading.Event()      # set by callbacks when the worker has something to do
        self.worker: SupervisedWorker | None = None
        self.setup()
        if start:
            self.start()

    # -- hooks --------------------------------------------------------------------------------------------------
    def config_overrides(self) -> dict | None:
        """Overrides of the config file's sections from the node's own settings (none by default)."""
        return None

    def setup(self) -> None:
        """The node's state, subscriptions, publishers and timers (``settings`` and ``config`` are set)."""

    def prepare(self) -> None:
        """Work before the worker starts that depends on the thread pools (loading and warming a model)."""

    @abstractmethod
    def work(self) -> None:
        """The worker's loop: runs until ``stopping`` is set."""

    def ready_message(self) -> str:
        """The log line that says the node is ready (after ``ready: ``)."""
        return "running"

    def health_values(self) -> dict[str, str]:
        """The node's own diagnostics values."""
        return {}

    def health_state(self) -> tuple[int, str | None]:
        """(level, message) from the node's own state; message None: the default ("rejected inputs", the worker's
        restart or "ok")."""
        return OK, None

    def close(self) -> None:
        """Release what the node holds, once the worker has stopped (files, buffers, a final checkpoint)."""

    # -- skeleton -----------------------------------------------------------------------------------------------
    def _settings_changed(self, settings) -> None:
        self.settings = settings

    def start(self) -> None:
        """Prepare, publish diagnostics, start the worker and say ready; once."""
        if self.worker is not None:
            raise RuntimeError(f"{self.NAME}: already started")
        self.prepare()
        publish_health(self, self.health, period_s=self.settings.diagnostics_period_s)
        stall_s = getattr(self.settings, self.STALL_SETTING) if self.STALL_SETTING else 0.0
        self.worker = SupervisedWorker(f"{self.NAME}-worker", self.work, stop=self.stopping,
                                       log=self.get_logger().error, stall_s=stall_s)
        self.worker.start()
        self.get_logger().info(f"ready: {self.ready_message()}")

    @classmethod
    def main(cls, args: list[str] | None = None) -> None:
        """The node's process: build it (not started), set the process's thread pools from its settings, start
        it and spin (``ros_types.spin_node``: one executor thread, errors at start-up as one line)."""
        def build() -> WorkerNode:
            node = cls(start=False)
            try:
                set_thread_pools([node])
                node.start()
            except BaseException:
                node.destroy_node()
                raise
            return node

        build.__name__ = cls.__name__
        spin_node(build, args, name=cls.NAME)

    def subscribe_tf(self, on_transforms: Callable[[list[StampedTransform], bool], None], *,
                     qos: QoSProfile = TF_QOS, callback_group=None) -> None:
        """Subscribe /tf and /tf_static (latched); ``on_transforms(transforms, static)`` gets each message's
        transforms. A malformed message is dropped and counted (``rejected.malformed_tf``)."""
        def convert(msg: TFMessage, static: bool) -> None:
            try:
                transforms = tf_message_to_transforms(msg)
            except ValueError as err:
                self.rejects.reject("malformed_tf", str(err))
                return
            on_transforms(transforms, static)

        topics = self.config.topics
        self.create_subscription(TFMessage, topics.tf, lambda m: convert(m, False), qos,
                                 callback_group=callback_group)
        self.create_subscription(TFMessage, topics.tf_static, lambda m: convert(m, True), TF_STATIC_QOS,
                                 callback_group=callback_group)

    def health(self) -> NodeHealth:
        """The node's values, its rejected inputs by reason and its worker's state; the level is the worst of the
        three (a dead or stalled worker is ERROR, with its reason as the message)."""
        own_level, message = self.health_state()
        worker_level = self.worker.level(self.stopping.is_set()) if self.worker is not None else OK
        level = max(own_level, WARN if self.rejects.counts else OK, worker_level)
        values = {**self.health_values(), **{f"rejected.{k}": str(v) for k, v in self.rejects.counts.items()},
                  **(self.worker.values() if self.worker is not None else {})}
        if worker_level == ERROR:
            message = self.worker.problem()
        elif message is None:
            message = "rejected inputs" if self.rejects.counts else \
                "the worker failed and was restarted" if worker_level else "ok"
        return NodeHealth(name=f"selfsup_motion/{self.NAME}", level=level, message=message, values=values)

    def destroy_node(self) -> None:
        self.stopping.set()
        self.wake.set()
        if self.worker is not None:
            self.worker.join(timeout=self.JOIN_TIMEOUT_S)
        self.close()
        super().destroy_node()


def set_thread_pools(nodes: Iterable[Node], log: Callable[[str], None] | None = None) -> int:
    """Set torch's, OpenCV's and the BLAS libraries' thread pools, which the whole process shares, from the nodes'
    ``num_threads`` settings (``core.thread_pools``): the largest, when several nodes share one process. Returns the
    number set (0 = none of the nodes has the setting: the pools are left alone and torch is not imported)."""
    wanted = {node.get_name(): node.settings.num_threads for node in nodes
              if isinstance(getattr(getattr(node, "settings", None), "num_threads", None), int)}
    if not wanted:
        return 0
    threads = max(wanted.values())
    limit_thread_pools(threads)
    if log is not None and len(wanted) > 1:
        log(f"torch / OpenCV / BLAS threads: {threads} for the process (the largest of {wanted})")
    return threads
