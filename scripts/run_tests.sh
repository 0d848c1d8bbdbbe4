#!/usr/bin/env bash
# Run the test suite in the project environment. pytest's exit code 5 (no tests collected) counts as a failure.
set -uo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
# shellcheck disable=SC1091
. scripts/env.sh
# A private DDS domain per run, so concurrent runs on one machine do not see each other's topics.
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(( ($$ % 100) + 100 ))}"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
python -m pytest "$@"
rc=$?
if [ "$rc" -eq 5 ]; then
  echo "[tests] error: pytest collected no tests" >&2
  exit 1
fi
exit "$rc"
