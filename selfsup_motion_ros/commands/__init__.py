"""Subcommands of ``selfsup-motion``; see ``selfsup_motion_ros.cli.COMMANDS``."""
