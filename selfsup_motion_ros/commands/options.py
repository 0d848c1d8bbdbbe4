"""Command-line options that several subcommands share."""

from __future__ import annotations

import argparse


def add_preset_option(parser: argparse.ArgumentParser) -> None:
    """``--preset NAME`` (repeatable): presets laid over ``--config`` in order (``core.config.preset_path``)."""
    parser.add_argument("--preset", action="append", default=[], metavar="NAME",
                        help="lay a preset over the config: config/presets/NAME.yaml or a YAML file (a rig, a "
                             "traffic mix); repeatable, applied in order")
