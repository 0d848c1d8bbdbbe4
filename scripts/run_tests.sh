#!/usr/bin/env bash
# Run the test suite in the project environment. pytest's exit code 5 (no tests collected) counts as a failure.
# Every test has a timeout (pyproject.toml); the whole run has one too (SUITE_TIMEOUT_S), so nothing can hang CI.
set -uo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
# shellcheck disable=SC1091
. scripts/env.sh
# A private DDS domain per run, so concurrent runs on one machine do not see each other's topics.
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(( ($$ % 100) + 100 ))}"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
start=$(date +%s)
timeout --kill-after=30 "${SUITE_TIMEOUT_S:-2700}" python -m pytest "$@"
rc=$?
echo "[tests] wall time $(( $(date +%s) - start )) s, exit code $rc"
if [ "$rc" -eq 124 ] || [ "$rc" -eq 137 ]; then
  echo "[tests] error: the suite ran past ${SUITE_TIMEOUT_S:-2700} s and was stopped" >&2
  exit 1
fi
if [ "$rc" -eq 5 ]; then
  echo "[tests] error: pytest collected no tests" >&2
  exit 1
fi
exit "$rc"
