"""Start the online system from one YAML: the bag player, labeler, trainer and predictor (and optionally a recorder)
as separate processes, or (``launch.single_process``) in one process with a multi-threaded executor.

The YAML has a ``launch:`` section and one section per node in ROS 2 params-file form
(``<node>: {ros__parameters: {...}}``); each process gets its own section through ``--ros-args --params-file``.
The run ends when the player reaches the end of its bag (or on Ctrl-C): every node gets SIGINT, writes what it owes
(the trainer its final checkpoint) and exits; a node that does not exit in time is killed.
"""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from selfsup_motion_ros.core.checks import require
from selfsup_motion_ros.ros_env import workspace_environment

# process name -> (module with main(), ROS node name, node class)
NODES = {
    "player": ("selfsup_motion_ros.nodes.player", "bag_player", "BagPlayer"),
    "labeler": ("selfsup_motion_ros.nodes.labeler", "labeler", "LabelerNode"),
    "trainer": ("selfsup_motion_ros.nodes.trainer", "trainer", "TrainerNode"),
    "predictor": ("selfsup_motion_ros.nodes.predictor", "predictor", "PredictorNode"),
    "recorder": ("selfsup_motion_ros.nodes.recorder", "recorder", "RecorderNode"),
}


@dataclass(frozen=True)
class LaunchConfig:
    """The ``launch:`` section.

    Attributes:
        processes: which nodes to start (names of ``NODES``), in start order.
        use_sim_time: nodes follow the player's /clock (the project's nodes work on message stamps and do not need
            it; rclpy's time source wakes a node's executor at every /clock message, which costs CPU).
        ready_timeout_s: how long the nodes may take to start (load models, subscribe) before the player starts [s].
        linger_s: after the player ends, how long the others keep running to finish their work [s].
        shutdown_timeout_s: how long a node may take to exit after SIGINT before it is killed [s].
        record_topics: what ``--record`` writes, as ``topic:type`` (or a bare topic, typed when it appears).
        nice: process -> niceness added to it (e.g. trainer: 10), so that on a small machine the predictor keeps
            its latency while the labeler and trainer use what CPU is left (separate processes only).
        single_process: run every node in this process with one multi-threaded executor (the nodes then share
            the interpreter, so heavy work of one node slows the callbacks of the others).
        on_failure: process -> ``restart`` or ``shutdown``: what a node that dies (non-zero exit, a kill) does to the
            system; by default the labeler, trainer and predictor are restarted (the trainer resumes from its
            newest checkpoint, the predictor keeps serving while the others come back), anything else shuts down.
        max_restarts: restarts of one process before its failure shuts the system down.
        restart_backoff_s: wait before the first restart of a process; doubled for each further one [s].
    """

    processes: tuple[str, ...] = ("player", "labeler", "trainer", "predictor")
    use_sim_time: bool = False
    ready_timeout_s: float = 180.0
    linger_s: float = 3.0
    shutdown_timeout_s: float = 60.0
    record_topics: tuple[str, ...] = (
        "/motion/bev_flow:selfsup_motion_msgs/msg/BevFlowGrid", "/motion/speed:nav_msgs/msg/OccupancyGrid",
        "/motion/moving:nav_msgs/msg/OccupancyGrid", "/motion/arrows:visualization_msgs/msg/MarkerArray",
        "/motion/flow_image:sensor_msgs/msg/Image", "/diagnostics:diagnostic_msgs/msg/DiagnosticArray")
    nice: dict[str, int] = dataclasses.field(default_factory=dict)
    single_process: bool = False
    on_failure: dict[str, str] = dataclasses.field(
        default_factory=lambda: {"labeler": "restart", "trainer": "restart", "predictor": "restart"})
    max_restarts: int = 3
    restart_backoff_s: float = 2.0

    def __post_init__(self) -> None:
        unknown = [p for p in self.processes if p not in NODES]
        if unknown:
            raise ValueError(f"launch.processes: unknown node(s) {unknown}; known: {sorted(NODES)}")
        unknown = [p for p in self.nice if p not in NODES]
        if unknown:
            raise ValueError(f"launch.nice: unknown node(s) {unknown}; known: {sorted(NODES)}")
        unknown = [p for p in self.on_failure if p not in NODES]
        bad = {p: v for p, v in self.on_failure.items() if v not in FAILURE_POLICIES}
        if unknown or bad:
            raise ValueError(f"launch.on_failure: unknown node(s) {unknown} or policies {bad}; nodes "
                             f"{sorted(NODES)}, policies {FAILURE_POLICIES}")
        require("launch.", ">= 0", max_restarts=self.max_restarts, restart_backoff_s=self.restart_backoff_s)

    def failure_action(self, name: str, restarts: int) -> tuple[str, float]:
        """What to do when process ``name`` has died after ``restarts`` restarts: (``restart``, delay [s]) or
        (``shutdown``, 0)."""
        if self.on_failure.get(name, "shutdown") == "restart" and restarts < self.max_restarts:
            return "restart", self.restart_backoff_s * 2 ** restarts
        return "shutdown", 0.0


FAILURE_POLICIES = ("restart", "shutdown")


@dataclass
class LaunchFile:
    launch: LaunchConfig
    node_parameters: dict[str, dict] = field(default_factory=dict)  # process name -> ros__parameters


def read_launch_file(path: str | Path, *, overrides: dict[str, dict] | None = None) -> LaunchFile:
    """Parse a launch YAML; ``overrides`` (process -> parameters) win over the file's."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"launch file not found: {path}")
    data = yaml.safe_load(path.read_text()) or {}
    section = data.pop("launch", {}) or {}
    known = {f.name for f in dataclasses.fields(LaunchConfig)}
    if set(section) - known:
        raise ValueError(f"{path}: launch: unknown key(s) {sorted(set(section) - known)}; known: {sorted(known)}")
    launch = LaunchConfig(**{k: tuple(v) if isinstance(v, list) else (dict(v) if isinstance(v, dict) else v)
                             for k, v in section.items()})
    params = {}
    for name, body in data.items():
        if name not in NODES:
            raise ValueError(f"{path}: section {name!r} is not a node; known: {sorted(NODES)}")
        if not isinstance(body, dict) or set(body) != {"ros__parameters"}:
            raise ValueError(f"{path}: section {name!r} must hold exactly 'ros__parameters'")
        params[name] = dict(body["ros__parameters"] or {})
    for name, extra in (overrides or {}).items():
        params[name] = {**params.get(name, {}), **extra}
    return LaunchFile(launch, params)


class _Process:
    def __init__(self, name: str, args: list[str], env: dict[str, str], *, nice: int = 0) -> None:
        self.name = name
        self.popen = subprocess.Popen(args, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                      bufsize=1, preexec_fn=(lambda: os.nice(nice)) if nice else None)
        self.ready = threading.Event()  # set when the node logs "ready:" (model loaded, topics subscribed)
        self._pump = threading.Thread(target=self._forward, daemon=True)
        self._pump.start()

    def _forward(self) -> None:
        for line in self.popen.stdout:
            if "ready:" in line:
                self.ready.set()
            sys.stdout.write(f"[{self.name}] {line}")
            sys.stdout.flush()

    def stop(self, timeout_s: float) -> int:
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGINT)
            try:
                self.popen.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                print(f"[launch] {self.name} did not exit within {timeout_s} s; killing it", flush=True)
                self.popen.kill()
                self.popen.wait()
        self._pump.join(timeout=5.0)
        return self.popen.returncode


def _wait_ready(processes: list[_Process], *, timeout_s: float) -> None:
    """Block until every process has logged "ready:"; a process that exits first, or the timeout, is an error."""
    deadline = time.monotonic() + timeout_s
    for proc in processes:
        while not proc.ready.wait(timeout=0.2):
            if proc.popen.poll() is not None:
                raise RuntimeError(f"{proc.name} exited with {proc.popen.returncode} before it was ready")
            if time.monotonic() > deadline:
                raise RuntimeError(f"{proc.name} was not ready within {timeout_s} s")


def _node_parameters(launch_file: LaunchFile, record: str | None) -> tuple[list[str], dict[str, dict]]:
    cfg = launch_file.launch
    names = list(cfg.processes) + (["recorder"] if record else [])
    params = {name: dict(launch_file.node_parameters.get(name, {})) for name in names}
    if record:
        params["recorder"].update(out=str(record), topics=list(cfg.record_topics))
    for name in names:  # the player makes /clock; everyone else follows it
        params[name]["use_sim_time"] = bool(cfg.use_sim_time and name != "player")
    return names, params


def launch(launch_file: LaunchFile, *, record: str | None = None) -> dict[str, int]:
    """Run the nodes until the player ends or Ctrl-C; returns each process's (or node's) exit code."""
    if launch_file.launch.single_process:
        return launch_single_process(launch_file, record=record)
    cfg = launch_file.launch
    names, params = _node_parameters(launch_file, record)
    env = workspace_environment(dict(os.environ))
    processes: list[_Process] = []
    commands: dict[str, list[str]] = {}
    codes: dict[str, int] = {}
    with tempfile.TemporaryDirectory(prefix="selfsup-launch-") as tmp:
        try:
            # The recorder starts first so it sees the first outputs; the player last, once everyone listens.
            order = sorted(names, key=lambda n: (n != "recorder", n == "player"))
            for name in order:
                module, node_name, _ = NODES[name]
                params_file = Path(tmp) / f"{name}.yaml"
                params_file.write_text(yaml.safe_dump({node_name: {"ros__parameters": params[name]}}))
                args = [sys.executable, "-m", module, "--ros-args", "--params-file", str(params_file)]
                if name == "player":
                    _wait_ready(processes, timeout_s=cfg.ready_timeout_s)
                processes.append(_Process(name, args, env, nice=cfg.nice.get(name, 0)))
                commands[name] = args
            player = next((p for p in processes if p.name == "player"), None)
            restarts: dict[str, int] = {}
            while True:
                if player is not None and player.popen.poll() is not None:
                    print(f"[launch] player finished; stopping the others in {cfg.linger_s} s", flush=True)
                    time.sleep(cfg.linger_s)
                    break
                failed = [p for p in processes if p.popen.poll() not in (None, 0) and p.name != "player"]
                if player is not None and player.popen.poll() not in (None, 0):
                    failed.insert(0, player)
                stop = False
                for proc in failed:
                    action, delay = cfg.failure_action(proc.name, restarts.get(proc.name, 0))
                    if action == "shutdown":
                        print(f"[launch] {proc.name} exited with {proc.popen.returncode}; stopping", flush=True)
                        stop = True
                        break
                    restarts[proc.name] = restarts.get(proc.name, 0) + 1
                    print(f"[launch] {proc.name} exited with {proc.popen.returncode}; restart "
                          f"{restarts[proc.name]}/{cfg.max_restarts} in {delay:.0f} s", flush=True)
                    time.sleep(delay)
                    processes[processes.index(proc)] = _Process(proc.name, commands[proc.name], env,
                                                                nice=cfg.nice.get(proc.name, 0))
                if stop:
                    break
                time.sleep(0.2)
        except KeyboardInterrupt:
            print("[launch] Ctrl-C: stopping", flush=True)
        except RuntimeError as err:
            print(f"[launch] {err}; stopping", flush=True)
            codes["launch"] = 1
        finally:
            # Stop in reverse start order: the player first, the recorder last (it records the final outputs).
            for proc in reversed(processes):
                codes[proc.name] = proc.stop(cfg.shutdown_timeout_s)
    return codes


def launch_single_process(launch_file: LaunchFile, *, record: str | None = None) -> dict[str, int]:
    """Every node in this process on one MultiThreadedExecutor; the player plays in its own thread."""
    import importlib

    import rclpy
    from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor

    cfg = launch_file.launch
    names, params = _node_parameters(launch_file, record)
    with tempfile.TemporaryDirectory(prefix="selfsup-launch-") as tmp:
        params_file = Path(tmp) / "nodes.yaml"
        params_file.write_text(yaml.safe_dump({NODES[n][1]: {"ros__parameters": params[n]} for n in names}))
        rclpy.init(args=["selfsup-motion-launch", "--ros-args", "--params-file", str(params_file)])
        nodes = {}
        stop = threading.Event()
        rclpy.get_default_context().on_shutdown(stop.set)
        try:
            for name in sorted(names, key=lambda n: n == "player"):
                module, _, cls = NODES[name]
                nodes[name] = getattr(importlib.import_module(module), cls)()
            executor = MultiThreadedExecutor(num_threads=max(4, len(nodes)))
            for node in nodes.values():
                executor.add_node(node)
            spinner = threading.Thread(target=executor.spin, daemon=True)
            spinner.start()
            if "player" in nodes:
                nodes["player"].play(stop)
                print(f"[launch] player finished; stopping the others in {cfg.linger_s} s", flush=True)
                stop.wait(cfg.linger_s)
            else:
                stop.wait()
            executor.shutdown()
        except (KeyboardInterrupt, ExternalShutdownException):
            print("[launch] stopping", flush=True)
        finally:
            for node in reversed(list(nodes.values())):
                node.destroy_node()
            rclpy.try_shutdown()
    return {name: 0 for name in nodes}
