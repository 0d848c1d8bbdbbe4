"""The online system's launch description, read from a launch file in ROS 2's YAML launch format.

The same file runs under ``ros2 launch selfsup_motion_ros online.launch.yaml`` where ROS 2 is installed and under
``selfsup-motion launch`` here, so there is one description of what runs. This reader takes the part of the format
that the file needs and refuses the rest by name (as ``ros2 launch`` refuses unknown attributes):

- entities ``arg`` (name, default, description), ``group`` (a list of entities, or ``children`` with ``scoped`` /
  ``forwarding``), ``push-ros-namespace`` (namespace) and ``node`` (pkg, exec, name, namespace, param, remap,
  launch-prefix, respawn, respawn_delay, respawn_max_retries, sigterm_timeout, on_exit, output, if, unless);
- ``param`` entries ``from: FILE`` (a ROS params file: node keys may be nested, absolute or relative, with ``*`` and
  ``/**`` wildcards) and ``name`` / ``value``; ``remap`` entries ``from`` / ``to``;
- substitutions ``$(var NAME)``, ``$(env NAME [DEFAULT])`` and ``$(find-pkg-share PACKAGE)``.

Launch arguments the supervisor reads (``ros2 launch`` declares them and has no use for them): ``ready_timeout_s``,
``linger_s`` and ``single_process`` (see ``Supervision``).
"""

from __future__ import annotations

import dataclasses
import os
import re
import shlex
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

PACKAGE = "selfsup_motion_ros"
# ``ros2 run`` executable -> (module with main(), node class)
EXECUTABLES = {
    "bag_player": ("selfsup_motion_ros.nodes.player", "BagPlayer"),
    "labeler": ("selfsup_motion_ros.nodes.labeler", "LabelerNode"),
    "trainer": ("selfsup_motion_ros.nodes.trainer", "TrainerNode"),
    "predictor": ("selfsup_motion_ros.nodes.predictor", "PredictorNode"),
    "recorder": ("selfsup_motion_ros.nodes.recorder", "RecorderNode"),
}
_NODE_KEYS = {"pkg", "exec", "name", "namespace", "param", "remap", "launch-prefix", "respawn", "respawn_delay",
              "respawn_max_retries", "sigterm_timeout", "on_exit", "output", "if", "unless"}
_SUBSTITUTION = re.compile(r"\$\(([a-z-]+)((?:\s+[^\s)]+)*)\s*\)")
_TRUE, _FALSE = ("true", "1"), ("false", "0", "")


@dataclass(frozen=True)
class LaunchNode:
    """One node of the description, its substitutions done.

    Attributes:
        executable: the ``ros2 run`` executable (a key of ``EXECUTABLES``).
        name / namespace: the node's name and absolute namespace (``/`` = the root).
        parameters: its ``ros__parameters``, merged in the order the ``param`` entries give them.
        remaps: ``(from, to)`` remapping rules.
        prefix: the ``launch-prefix`` command words (e.g. ``nice -n 10``), run before the node's command.
        respawn / respawn_delay_s / respawn_max_retries: start the node again when it exits while the system runs,
            after the delay [s], at most this many times (-1 = always).
        sigterm_timeout_s: how long it may take to exit after SIGINT before it is killed [s].
        shutdown_on_exit: its exit stops the whole system (``on_exit: shutdown``; the bag player's end).
    """

    executable: str
    name: str
    namespace: str = "/"
    parameters: dict[str, Any] = field(default_factory=dict)
    remaps: tuple[tuple[str, str], ...] = ()
    prefix: tuple[str, ...] = ()
    respawn: bool = False
    respawn_delay_s: float = 0.0
    respawn_max_retries: int = -1
    sigterm_timeout_s: float = 5.0
    shutdown_on_exit: bool = False

    @property
    def key(self) -> str:
        """The node's fully qualified name without the leading ``/`` (``predictor``, ``car1/predictor``)."""
        return f"{self.namespace.strip('/')}/{self.name}".lstrip("/")

    @property
    def fully_qualified_name(self) -> str:
        return f"/{self.key}"

    def ros_arguments(self) -> list[str]:
        """``--ros-args`` words naming the node, its namespace and remaps (the parameters travel in a file)."""
        words = ["-r", f"__node:={self.name}", "-r", f"__ns:={self.namespace}"]
        for source, target in self.remaps:
            words += ["-r", f"{source}:={target}"]
        return words


@dataclass(frozen=True)
class Supervision:
    """What ``selfsup-motion launch`` does around the nodes (its launch arguments).

    Attributes:
        ready_timeout_s: how long the nodes may take to start (load models, subscribe) before the nodes that
            stop the system on exit (the bag player) start [s].
        linger_s: after such a node ends, how long the others keep running to finish their work [s].
        single_process: every node in one process with one multi-threaded executor (they then share the
            interpreter, so heavy work of one node slows the callbacks of the others).
    """

    ready_timeout_s: float = 180.0
    linger_s: float = 3.0
    single_process: bool = False


@dataclass(frozen=True)
class LaunchDescription:
    nodes: tuple[LaunchNode, ...]
    supervision: Supervision = Supervision()

    def node(self, key: str) -> LaunchNode:
        """The node whose ``key`` (``predictor``, ``car1/predictor``) is given."""
        for node in self.nodes:
            if node.key == key:
                return node
        raise KeyError(f"no node {key!r} in the launch description; it has {[n.key for n in self.nodes]}")

    def with_parameters(self, overrides: dict[str, dict[str, Any]]) -> LaunchDescription:
        """A copy whose nodes (by ``key``) get these parameters over their own."""
        unknown = sorted(set(overrides) - {n.key for n in self.nodes})
        if unknown:
            raise ValueError(f"parameter overrides for node(s) {unknown} not in the launch description; it has "
                             f"{[n.key for n in self.nodes]}")
        nodes = tuple(dataclasses.replace(n, parameters={**n.parameters, **overrides.get(n.key, {})})
                      for n in self.nodes)
        return dataclasses.replace(self, nodes=nodes)

    def only(self, keys: tuple[str, ...]) -> LaunchDescription:
        """A copy with only these nodes."""
        missing = sorted(set(keys) - {n.key for n in self.nodes})
        if missing:
            raise ValueError(f"node(s) {missing} not in the launch description")
        return dataclasses.replace(self, nodes=tuple(n for n in self.nodes if n.key in keys))


def read_launch_file(path: str | Path, *, arguments: dict[str, str] | None = None) -> LaunchDescription:
    """Parse a YAML launch file with launch ``arguments`` (``name -> value``, as ``ros2 launch FILE name:=value``).

    Raises:
        FileNotFoundError: no such file (or a ``param from`` file is missing).
        ValueError: not a launch file of the supported form, an unknown entity, attribute, substitution or
            argument, or an argument without a value; the message names it.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"launch file not found: {path}")
    tree = _yaml(path)
    if not isinstance(tree, dict) or list(tree) != ["launch"] or not isinstance(tree["launch"], list):
        raise ValueError(f"{path}: a YAML launch file has one root, 'launch:', holding a list of entities")
    reader = _Reader(path, dict(arguments or {}))
    reader.entities(tree["launch"], namespace="/")
    unknown = sorted(set(reader.given) - set(reader.declared))
    if unknown:
        raise ValueError(f"{path}: unknown launch argument(s) {unknown}; declared: {sorted(reader.declared)}")
    values = reader.values
    supervision = Supervision(
        ready_timeout_s=float(values.get("ready_timeout_s", Supervision.ready_timeout_s)),
        linger_s=float(values.get("linger_s", Supervision.linger_s)),
        single_process=_boolean(values.get("single_process", "false"), "single_process"))
    return LaunchDescription(nodes=tuple(reader.nodes), supervision=supervision)


class _Reader:
    def __init__(self, path: Path, given: dict[str, str]) -> None:
        self.path, self.given = path, given
        self.declared: set[str] = set()
        self.values: dict[str, str] = {}
        self.nodes: list[LaunchNode] = []

    def fail(self, text: str) -> ValueError:
        return ValueError(f"{self.path}: {text}")

    def entities(self, entities: list, *, namespace: str) -> str:
        for entity in entities:
            if not isinstance(entity, dict) or len(entity) != 1:
                raise self.fail(f"an entity is a mapping with one key, its type; got {entity!r}")
            (kind, body), = entity.items()
            if kind == "arg":
                self.argument(self.attributes(kind, body, {"name", "default", "description"}))
            elif kind == "group":
                attrs = {"children": body} if isinstance(body, list) else \
                    self.attributes(kind, body, {"children", "scoped", "forwarding"})
                inner = self.entities(attrs.get("children", []), namespace=namespace)
                if not _boolean(self.text(attrs.get("scoped", "true")), "scoped"):
                    namespace = inner  # an unscoped group's namespace goes on after it
            elif kind in ("push-ros-namespace", "push_ros_namespace"):
                pushed = self.text(self.attributes(kind, body, {"namespace"})["namespace"])
                if pushed.startswith("/"):  # absolute: replaces the namespace, as launch_ros does
                    namespace = f"/{pushed.strip('/')}" if pushed.strip("/") else "/"
                elif pushed.strip("/"):
                    namespace = f"{namespace.rstrip('/')}/{pushed.strip('/')}"
            elif kind == "node":
                self.node(self.attributes(kind, body, _NODE_KEYS), namespace=namespace)
            else:
                raise self.fail(f"entity {kind!r} is not supported here; supported: arg, group, push-ros-namespace, "
                                f"node")
        return namespace

    def attributes(self, kind: str, body: Any, known: set[str]) -> dict:
        if not isinstance(body, dict):
            raise self.fail(f"{kind}: expected a mapping of attributes, got {body!r}")
        unknown = sorted(set(body) - known)
        if unknown:
            raise self.fail(f"{kind}: unknown attribute(s) {unknown}; known: {sorted(known)}")
        return body

    def argument(self, attrs: dict) -> None:
        name = attrs.get("name")
        if not name:
            raise self.fail("arg: 'name' is required")
        self.declared.add(name)
        if name in self.given:
            self.values[name] = str(self.given[name])
        elif "default" in attrs:
            self.values[name] = self.text(attrs["default"])
        else:
            raise self.fail(f"launch argument {name!r} has no default and no value was given ({name}:=VALUE)")

    def text(self, value: Any) -> str:
        """A string attribute with its substitutions performed."""
        if not isinstance(value, str):
            return str(value)

        def perform(match: re.Match) -> str:
            kind, words = match[1], match[2].split()
            if kind == "var" and len(words) == 1:
                if words[0] not in self.values:
                    raise self.fail(f"$(var {words[0]}): no launch argument {words[0]!r} declared before it")
                return self.values[words[0]]
            if kind == "env" and len(words) in (1, 2):
                default = words[1] if len(words) == 2 else None
                if words[0] not in os.environ and default is None:
                    raise self.fail(f"$(env {words[0]}): the environment has no {words[0]} and no default is given")
                return os.environ.get(words[0], default)
            if kind == "find-pkg-share" and len(words) == 1:
                return str(package_share(words[0]))
            raise self.fail(f"substitution {match[0]!r} is not supported here; supported: $(var NAME), "
                            f"$(env NAME [DEFAULT]), $(find-pkg-share PACKAGE)")

        return _SUBSTITUTION.sub(perform, value)

    def condition(self, attrs: dict) -> bool:
        if "if" in attrs and not _boolean(self.text(attrs["if"]), "if"):
            return False
        return not ("unless" in attrs and _boolean(self.text(attrs["unless"]), "unless"))

    def node(self, attrs: dict, *, namespace: str) -> None:
        if not self.condition(attrs):
            return
        package, executable = self.text(attrs.get("pkg", "")), self.text(attrs.get("exec", ""))
        if package != PACKAGE or executable not in EXECUTABLES:
            raise self.fail(f"node: this launcher starts the {PACKAGE} executables {sorted(EXECUTABLES)}; got pkg "
                            f"{package!r} exec {executable!r}")
        name = self.text(attrs.get("name", executable))
        own = self.text(attrs.get("namespace", "")).strip("/")
        if "namespace" in attrs and self.text(attrs["namespace"]).startswith("/"):
            namespace = f"/{own}" if own else "/"  # an absolute namespace replaces the pushed one
        elif own:
            namespace = f"{namespace.rstrip('/')}/{own}"
        draft = LaunchNode(executable=executable, name=name, namespace=namespace)
        parameters: dict[str, Any] = {}
        for entry in attrs.get("param", []) or []:
            if not isinstance(entry, dict):
                raise self.fail(f"node {name}: a param entry is a mapping, got {entry!r}")
            if set(entry) == {"from"}:
                parameters.update(params_file_section(Path(self.text(entry["from"])), draft.fully_qualified_name))
            elif set(entry) == {"name", "value"}:
                parameters[entry["name"]] = _parameter_value(entry["value"], self.text)
            else:
                raise self.fail(f"node {name}: a param entry is 'from: FILE' or 'name' + 'value', got {entry!r}")
        remaps = []
        for entry in attrs.get("remap", []) or []:
            if not isinstance(entry, dict) or set(entry) != {"from", "to"}:
                raise self.fail(f"node {name}: a remap entry has 'from' and 'to', got {entry!r}")
            remaps.append((self.text(entry["from"]), self.text(entry["to"])))
        on_exit = self.text(attrs.get("on_exit", ""))
        if on_exit not in ("", "shutdown"):
            raise self.fail(f"node {name}: on_exit must be 'shutdown', got {on_exit!r}")
        self.nodes.append(dataclasses.replace(
            draft, parameters=parameters, remaps=tuple(remaps),
            prefix=tuple(shlex.split(self.text(attrs.get("launch-prefix", "")))),
            respawn=_boolean(self.text(attrs.get("respawn", "false")), "respawn"),
            respawn_delay_s=float(attrs.get("respawn_delay", 0.0)),
            respawn_max_retries=int(attrs.get("respawn_max_retries", -1)),
            sigterm_timeout_s=float(attrs.get("sigterm_timeout", 5.0)), shutdown_on_exit=on_exit == "shutdown"))


def _boolean(text: str, what: str) -> bool:
    if text.strip().lower() in _TRUE:
        return True
    if text.strip().lower() in _FALSE:
        return False
    raise ValueError(f"{what}: expected true or false, got {text!r}")


def _parameter_value(value: Any, text) -> Any:
    """A ``param`` value: YAML types stay; a string is substituted and then read as YAML (``'2.0'`` is a float,
    ``'true'`` a bool), as launch_ros does."""
    if isinstance(value, list):
        return [_parameter_value(v, text) for v in value]
    if not isinstance(value, str):
        return value
    performed = text(value)
    try:
        parsed = yaml.safe_load(performed)
    except yaml.YAMLError:
        return performed
    return parsed if isinstance(parsed, (bool, int, float, str, list)) else performed


def params_file_section(path: Path, node_name: str) -> dict[str, Any]:
    """The ``ros__parameters`` that a ROS params file gives node ``node_name`` (fully qualified, e.g.
    ``/car1/predictor``): every section whose key matches, in file order (nested keys are joined by ``/``; a key
    without a leading ``/`` is absolute too; ``*`` matches one name, ``/**`` any namespace)."""
    if not path.is_file():
        raise FileNotFoundError(f"parameter file not found: {path}")
    data = _yaml(path) or {}
    out: dict[str, Any] = {}
    for key, parameters in _sections(data, prefix=""):
        if _key_pattern(key).fullmatch(node_name):
            out.update(parameters)
    return out


def _yaml(path: Path) -> Any:
    try:
        return yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise ValueError(f"{path}: not valid YAML: {err}") from None


def _sections(data: dict, *, prefix: str):
    for key, body in data.items():
        if key == "ros__parameters":
            yield prefix, body or {}
        elif isinstance(body, dict):
            yield from _sections(body, prefix=f"{prefix}/{str(key).strip('/')}")


def _key_pattern(key: str) -> re.Pattern:
    parts = [p for p in key.strip("/").split("/") if p]
    regex = ""
    for part in parts:
        regex += "(/[^/]+)*" if part == "**" else "/" + re.escape(part).replace(r"\*", "[^/]*")
    return re.compile(regex)


def package_share(package: str) -> Path:
    """The share directory of ``package`` in the ament index; for this package, the repository (which holds the
    same launch/ and config/) when the workspace is not built."""
    from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

    try:
        return Path(get_package_share_directory(package))
    except PackageNotFoundError:
        if package == PACKAGE:
            return Path(__file__).resolve().parents[1]
        raise ValueError(f"$(find-pkg-share {package}): package {package!r} is not in the ament index "
                         f"(AMENT_PREFIX_PATH)") from None
