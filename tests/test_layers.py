"""The package's floors: every import points down (docs/architecture.md, "Floors").

A module may import modules of a lower floor, and of its own floor only within its own package (``training.trainer``
may import ``training.batches``; ``sim`` may not import ``model``). The stages' config modules are the floor just
above core, so the composed ``selfsup_motion_ros.config.Config`` can be built of them and read by every stage.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "selfsup_motion_ros"

# Lowest first. A name is a module or a package (then every module under it, unless a more specific name is listed).
FLOORS: tuple[tuple[str, ...], ...] = (
    ("core",),
    ("adapters", "ros_env", "sim.config", "model.config", "labels.config", "training.config", "evaluation.config"),
    ("config",),
    ("sim", "model"),
    ("data",),
    ("labels",),
    ("training",),
    ("inference",),
    ("evaluation",),
    ("launch_description", "nodes"),
    ("launcher",),
    ("commands", "cli"),
)


def floor_of(module: str) -> tuple[int, str]:
    """(floor, the FLOORS name that places it) of a module name relative to the package, e.g. ``training.trainer``.
    The longest matching name wins."""
    best = None
    for level, names in enumerate(FLOORS):
        for name in names:
            if (module == name or module.startswith(name + ".")) and (best is None or len(name) > len(best[1])):
                best = (level, name)
    if best is None:
        raise LookupError(f"module {module} is on no floor of FLOORS: add it there")
    return best


def package_imports(path: Path) -> set[str]:
    """Modules of this package that ``path`` imports (relative names, e.g. ``core.geometry``), at any depth."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        names = []
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        for name in names:
            if name.startswith("selfsup_motion_ros."):
                relative = name.removeprefix("selfsup_motion_ros.")
                if _exists(relative):
                    found.add(relative)
    return found


def _exists(relative: str) -> bool:
    path = PACKAGE.joinpath(*relative.split("."))
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


def upward_imports(root: Path = PACKAGE) -> list[str]:
    """Every import of ``root``'s modules that breaks the floors, as 'importer -> imported (floor a -> floor b)'."""
    bad = []
    for path in sorted(root.rglob("*.py")):
        parts = path.relative_to(root).with_suffix("").parts
        module = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        if not module:
            continue
        level, name = floor_of(module)
        for target in sorted(package_imports(path)):
            target_level, target_name = floor_of(target)
            if target_level > level or (target_level == level and target_name != name):
                bad.append(f"{module} -> {target} (floor {level} {name} -> floor {target_level} {target_name})")
    return bad


@pytest.mark.timeout(60)
def test_no_module_imports_upward():
    assert upward_imports() == []


@pytest.mark.timeout(60)
def test_every_module_is_on_a_floor():
    for path in PACKAGE.rglob("*.py"):
        parts = path.relative_to(PACKAGE).with_suffix("").parts
        module = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        if module:
            floor_of(module)  # raises for a module no floor names


@pytest.mark.timeout(60)
def test_an_upward_import_is_found(tmp_path):
    """The check can fail: a core module that imports the trainer, and a sim module that imports the model."""
    (tmp_path / "core").mkdir()
    (tmp_path / "core" / "bad.py").write_text("from selfsup_motion_ros.training.trainer import Trainer\n")
    (tmp_path / "sim").mkdir()
    (tmp_path / "sim" / "bad.py").write_text("import selfsup_motion_ros.model.stpn\n")
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "fine.py").write_text("from selfsup_motion_ros.sim.scene import simulate_scene\n")
    assert upward_imports(tmp_path) == [
        "core.bad -> training.trainer (floor 0 core -> floor 6 training)",
        "sim.bad -> model.stpn (floor 3 sim -> floor 3 model)",
    ]


@pytest.mark.timeout(60)
def test_floor_of_takes_the_most_specific_name():
    assert floor_of("training.config") == (1, "training.config")
    assert floor_of("training.trainer") == (6, "training")
    assert floor_of("config") == (2, "config")
    with pytest.raises(LookupError, match="nowhere"):
        floor_of("nowhere")
