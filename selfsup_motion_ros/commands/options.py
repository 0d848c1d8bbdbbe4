"""Command-line options that several subcommands share."""

from __future__ import annotations

import argparse


def add_preset_option(parser: argparse.ArgumentParser) -> None:
    """``--preset NAME`` (repeatable): presets laid over ``--config`` in order (``config.preset_path``)."""
    parser.add_argument("--preset", action="append", default=[], metavar="NAME",
                        help="lay a preset over the config: config/presets/NAME.yaml or a YAML file (a rig, a "
                             "traffic mix); repeatable, applied in order")


def set_overrides(items: list[str], overrides: dict | None = None) -> dict:
    """``--set SECTION.KEY=VALUE`` items (YAML values) merged into ``overrides`` (a new dict when None)."""
    import yaml

    overrides = {} if overrides is None else overrides
    for item in items:
        key, eq, value = item.partition("=")
        path = key.split(".")
        if not eq or len(path) < 2 or not all(path):
            raise ValueError(f"--set takes SECTION.KEY=VALUE (e.g. train.labels=oracle), got {item!r}")
        node = overrides
        for part in path[:-1]:
            node = node.setdefault(part, {})
        node[path[-1]] = yaml.safe_load(value)
    return overrides


def use_train_threads(config) -> None:
    """Set this process's torch, OpenCV and BLAS threads to an offline run's ``train.num_threads`` (0: leave their
    defaults)."""
    if config.train.num_threads:
        from selfsup_motion_ros.core.thread_pools import limit_thread_pools

        limit_thread_pools(config.train.num_threads)
