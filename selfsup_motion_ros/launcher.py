"""Run a launch description (``launch_description``): every node as its own process, or (``single_process``) all of
them in this process with one multi-threaded executor.

Each node gets its parameters in a params file keyed by its fully qualified name, and its name, namespace and remaps
as ``--ros-args``. The nodes that stop the system on exit (``on_exit: shutdown``: the bag player) start last, once
the others have logged "ready:"; when one of them ends (or on Ctrl-C) the others keep running ``linger_s``, then
every node gets SIGINT in reverse start order, writes what it owes (the trainer its final checkpoint) and exits; a
node that does not exit within its ``sigterm_timeout`` is killed. A node with ``respawn`` that exits while the system
runs is started again after ``respawn_delay`` (the trainer resumes from its newest checkpoint, the predictor keeps
serving meanwhile); a node without it, or out of retries, that fails (non-zero exit) stops the system, and so does a
node that exits before it is ready (a bad parameter or file: starting it again would not help).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import yaml

from selfsup_motion_ros.launch_description import EXECUTABLES, LaunchDescription, LaunchNode
from selfsup_motion_ros.ros_env import workspace_environment


class _Process:
    def __init__(self, node: LaunchNode, args: list[str], env: dict[str, str]) -> None:
        self.node, self.args, self.env = node, args, env
        self.popen = subprocess.Popen(args, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                      bufsize=1)
        self.ready = threading.Event()  # set when the node logs "ready:" (model loaded, topics subscribed)
        self._pump = threading.Thread(target=self._forward, daemon=True)
        self._pump.start()

    @property
    def name(self) -> str:
        return self.node.key

    def _forward(self) -> None:
        for line in self.popen.stdout:
            if "ready:" in line:
                self.ready.set()
            sys.stdout.write(f"[{self.name}] {line}")
            sys.stdout.flush()

    def again(self) -> _Process:
        return _Process(self.node, self.args, self.env)

    def stop(self) -> int:
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGINT)
            try:
                self.popen.wait(timeout=self.node.sigterm_timeout_s)
            except subprocess.TimeoutExpired:
                print(f"[launch] {self.name} did not exit within {self.node.sigterm_timeout_s} s; killing it",
                      flush=True)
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


def failure_action(node: LaunchNode, restarts: int) -> tuple[str, float]:
    """What to do when ``node`` has died after ``restarts`` restarts: (``restart``, delay [s]) or (``shutdown``, 0)."""
    if node.respawn and (node.respawn_max_retries < 0 or restarts < node.respawn_max_retries):
        return "restart", node.respawn_delay_s
    return "shutdown", 0.0


def _start_order(description: LaunchDescription) -> list[LaunchNode]:
    # The recorder first so that it hears the first outputs; the nodes that end the system last, once all listen.
    return sorted(description.nodes, key=lambda n: (n.executable != "recorder", n.shutdown_on_exit))


def launch(description: LaunchDescription) -> dict[str, int]:
    """Run the nodes until a node with ``on_exit: shutdown`` ends, one fails, or Ctrl-C; returns each node's exit
    code (by ``key``)."""
    if description.supervision.single_process:
        return launch_single_process(description)
    supervision = description.supervision
    env = workspace_environment(dict(os.environ))
    processes: list[_Process] = []
    codes: dict[str, int] = {}
    with tempfile.TemporaryDirectory(prefix="selfsup-launch-") as tmp:
        try:
            for i, node in enumerate(_start_order(description)):
                params_file = Path(tmp) / f"{i}-{node.name}.yaml"
                params_file.write_text(yaml.safe_dump({node.fully_qualified_name: {"ros__parameters": node.parameters}}))
                module, _ = EXECUTABLES[node.executable]
                args = [*node.prefix, sys.executable, "-m", module, "--ros-args", *node.ros_arguments(),
                        "--params-file", str(params_file)]
                if node.shutdown_on_exit:  # the others are listening before it starts
                    _wait_ready([p for p in processes if not p.node.shutdown_on_exit],
                                timeout_s=supervision.ready_timeout_s)
                processes.append(_Process(node, args, env))
            restarts: dict[str, int] = {}
            while True:
                ended = [p for p in processes if p.node.shutdown_on_exit and p.popen.poll() is not None]
                if ended and ended[0].popen.returncode == 0:
                    print(f"[launch] {ended[0].name} finished; stopping the others in {supervision.linger_s} s",
                          flush=True)
                    time.sleep(supervision.linger_s)
                    break
                stop = False
                # A respawning node is started again whatever its exit code (as ros2 launch does); another node's
                # clean exit is its own business, a failure stops the system.
                exited = [p for p in processes if p.popen.poll() is not None and not p.node.shutdown_on_exit]
                for proc in [p for p in exited if p.node.respawn or p.popen.returncode != 0]:
                    action, delay = failure_action(proc.node, restarts.get(proc.name, 0))
                    if action == "shutdown":
                        print(f"[launch] {proc.name} exited with {proc.popen.returncode}; stopping", flush=True)
                        stop = True
                        break
                    restarts[proc.name] = restarts.get(proc.name, 0) + 1
                    retries = proc.node.respawn_max_retries
                    print(f"[launch] {proc.name} exited with {proc.popen.returncode}; restart {restarts[proc.name]}"
                          f"{f'/{retries}' if retries >= 0 else ''} in {delay:.0f} s", flush=True)
                    time.sleep(delay)
                    processes[processes.index(proc)] = proc.again()
                if stop:
                    break
                time.sleep(0.2)
        except KeyboardInterrupt:
            print("[launch] Ctrl-C: stopping", flush=True)
        except RuntimeError as err:
            print(f"[launch] {err}; stopping", flush=True)
            codes["launch"] = 1
        finally:
            # Reverse start order: the player first, the recorder last (it records the final outputs).
            for proc in reversed(processes):
                codes[proc.name] = proc.stop()
    return codes


def launch_single_process(description: LaunchDescription) -> dict[str, int]:
    """Every node in this process on one SingleThreadedExecutor; a node that ends the system plays in this thread.
    Names, namespaces and remaps are given per node (``NODE:__ns:=...``, ``NODE:FROM:=TO``); launch prefixes and
    respawn need processes and do not apply."""
    import importlib

    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    from selfsup_motion_ros.nodes.worker_node import WorkerNode, set_thread_pools

    supervision = description.supervision
    executables = [n.executable for n in description.nodes]
    if len(set(executables)) != len(executables):
        raise ValueError(f"single_process: one node per executable (the per-node rules address a node by the name "
                         f"its executable gives it), got {executables}")
    args = ["selfsup-motion-launch", "--ros-args"]
    for node in description.nodes:  # each node class names itself after its executable
        args += ["-r", f"{node.executable}:__node:={node.name}", "-r", f"{node.executable}:__ns:={node.namespace}"]
        for source, target in node.remaps:
            args += ["-r", f"{node.executable}:{source}:={target}"]
    with tempfile.TemporaryDirectory(prefix="selfsup-launch-") as tmp:
        params_file = Path(tmp) / "nodes.yaml"
        params_file.write_text(yaml.safe_dump({n.fully_qualified_name: {"ros__parameters": n.parameters}
                                               for n in description.nodes}))
        rclpy.init(args=[*args, "--params-file", str(params_file)])
        nodes = {}
        stop = threading.Event()
        rclpy.get_default_context().on_shutdown(stop.set)
        try:
            for node in _start_order(description):
                module, name = EXECUTABLES[node.executable]
                cls = getattr(importlib.import_module(module), name)
                nodes[node.key] = cls(start=False) if issubclass(cls, WorkerNode) else cls()
            # torch's and OpenCV's thread pools are the process's: set once for all nodes, then start the workers.
            set_thread_pools(nodes.values(), log=lambda line: print(f"[launch] {line}", flush=True))
            for started in nodes.values():
                if isinstance(started, WorkerNode):
                    started.start()
            # One executor thread, as in each node's own process (ros_types.spin_node says why).
            executor = SingleThreadedExecutor()
            for node in nodes.values():
                executor.add_node(node)
            spinner = threading.Thread(target=executor.spin, daemon=True)
            spinner.start()
            players = [n.key for n in description.nodes if n.shutdown_on_exit]
            if players:
                nodes[players[0]].play(stop)
                print(f"[launch] {players[0]} finished; stopping the others in {supervision.linger_s} s", flush=True)
                stop.wait(supervision.linger_s)
            else:
                stop.wait()
            executor.shutdown()
        except (KeyboardInterrupt, ExternalShutdownException):
            print("[launch] stopping", flush=True)
        finally:
            for node in reversed(list(nodes.values())):
                node.destroy_node()
            rclpy.try_shutdown()
    return {key: 0 for key in nodes}
