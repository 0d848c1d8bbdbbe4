"""The README's ``selfsup-motion`` commands, as written: each parses with its subcommand's own parser, and the
offline walk-through runs end to end in a scratch directory.

The run shrinks only the sizes (scene length, seed count, window budget) through ``SHRINK``, each of which must
match the README, so an edited command is still run, and a renamed option fails here rather than for a user.
"""

from __future__ import annotations

import argparse
import importlib
import json
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from selfsup_motion_ros.cli import COMMANDS

REPO = Path(__file__).resolve().parents[1]

# README text -> what the run uses instead; every key must occur in the README's commands.
SHRINK = {
    "--duration 20": "--duration 4",
    "--duration 12": "--duration 4",
    "--seeds 1-60": "--seeds 1-2",
    "--max-windows 65200": "--max-windows 16",
}


def readme_commands(text: str) -> list[str]:
    """The ``selfsup-motion ...`` lines of the README's indented code blocks, continuations joined, in order."""
    commands, current = [], None
    for line in text.splitlines():
        if current is not None:
            current += " " + line.strip().rstrip("\\").strip()
            if not line.rstrip().endswith("\\"):
                commands.append(current)
                current = None
        elif line.startswith("    selfsup-motion "):
            body = line.strip()
            if body.endswith("\\"):
                current = body.rstrip("\\").strip()
            else:
                commands.append(body)
    return [re.sub(r"\s+#.*$", "", c) for c in commands]


def parse(command: str) -> tuple[str, argparse.Namespace]:
    """The subcommand's name and its arguments, parsed by the parser ``selfsup-motion`` builds for it."""
    argv = shlex.split(command)[1:]
    name = argv[0]
    if name not in COMMANDS:
        pytest.fail(f"the README runs an unknown subcommand: {command}")
    parser = argparse.ArgumentParser(prog=f"selfsup-motion {name}", exit_on_error=False)
    importlib.import_module(f"selfsup_motion_ros.commands.{COMMANDS[name][0]}").add_arguments(parser)
    try:
        return name, parser.parse_args(argv[1:])
    except (argparse.ArgumentError, SystemExit) as err:  # argparse exits on a missing required argument
        pytest.fail(f"the README's command does not parse ({err}): {command}")


COMMANDS_IN_README = readme_commands((REPO / "README.md").read_text())


def test_readme_has_the_offline_walkthrough():
    names = [shlex.split(c)[1] for c in COMMANDS_IN_README]
    assert {"simulate", "train", "eval", "dataset"} <= set(names), names
    for text in SHRINK:
        assert any(text in c for c in COMMANDS_IN_README), f"SHRINK names {text!r}, which the README no longer has"


@pytest.mark.parametrize("command", COMMANDS_IN_README)
def test_readme_command_parses(command):
    name, args = parse(command)
    if name in ("eval", "train"):
        # Every bag the command names is read as a bag (an option taking several values once swallowed it).
        named = [w for w in shlex.split(command) if w.startswith("bags/")]
        read = list(getattr(args, "bags", [])) + list(getattr(args, "heldout", []))
        assert sorted(named) == sorted(read), (named, read)


@pytest.mark.parametrize("command", ["selfsup-motion eval bags/generated/x --checkpoint",
                                     "selfsup-motion eval bags/generated/x --out runs/x",
                                     "selfsup-motion evaluate bags/generated/x"])
def test_readme_parse_check_can_fail(command):
    with pytest.raises(pytest.fail.Exception):
        parse(command)


def cli_executable() -> list[str]:
    script = Path(sys.executable).parent / "selfsup-motion"
    return [str(script)] if script.is_file() else [sys.executable, "-m", "selfsup_motion_ros.cli"]


@pytest.mark.timeout(900)
def test_readme_offline_walkthrough_runs(tmp_path):
    (tmp_path / "config").symlink_to(REPO / "config")
    for command in COMMANDS_IN_README:
        for text, smaller in SHRINK.items():
            command = command.replace(text, smaller)
        done = subprocess.run(cli_executable() + shlex.split(command)[1:], cwd=tmp_path, capture_output=True,
                              text=True, timeout=600)
        assert done.returncode == 0, f"{command}\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
    metrics = json.loads((tmp_path / "runs/ss/eval/metrics.json").read_text())
    assert metrics, "eval wrote no metrics"
    assert list((tmp_path / "runs/big/checkpoints").glob("*.pt")), "the at-scale train saved no checkpoint"
