#!/usr/bin/env bash
# The main job (README): make or reuse a synthetic held-out bag, run the online system on it starting from
# models/cpu-small, and write runs/demo/report.md (selfsup_motion_ros/commands/demo.py).
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/env.sh
exec selfsup-motion demo "$@"
