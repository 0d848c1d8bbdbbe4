#!/usr/bin/env bash
# Make models/cpu-small/: the small offline-trained checkpoint the demo starts from.
# Simulates the training scenes (seeds 1 and 2, never the held-out 101-104), labels them and trains
# config/cpu_small.yaml self-supervised; the shipped file holds the weights and config only (no optimiser state).
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/env.sh
duration="${DURATION:-20}"
bags=()
for seed in 1 2; do
  bag="bags/generated/train-$seed"
  [ -e "$bag" ] || selfsup-motion simulate --seed "$seed" --duration "$duration" --out "$bag"
  bags+=("$bag")
done
selfsup-motion train --config config/cpu_small.yaml "${bags[@]}" --out runs/init-checkpoint --fresh
python - <<'PY'
from pathlib import Path
import shutil
from selfsup_motion_ros.training.checkpoint import load_checkpoint, save_checkpoint
trained = load_checkpoint("runs/init-checkpoint/checkpoints")
target = Path("models/cpu-small")
shutil.rmtree(target, ignore_errors=True)
path = save_checkpoint(target, model_state=trained.model_state, config=trained.config, step=trained.step,
                       epoch=trained.epoch, extra={"trained_on": ["train-1", "train-2"], "from": trained.checkpoint_id})
print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB)")
PY
