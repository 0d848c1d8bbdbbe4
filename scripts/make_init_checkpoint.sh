#!/usr/bin/env bash
# Make models/cpu-small/: the shipped default checkpoint, learned without labels.
# 1. the training data set: 60 synthetic scenes of 12 s with the scene mix (seeds 1-60, never the held-out 101-104
#    or 1001+), labelled with pseudo labels (config/dataset.yaml; resumable: rerun after an interruption);
# 2. a held-out bag of a seed nobody trains on, for the training curve;
# 3. self-supervised training on the pseudo labels (config/cpu_small.yaml), resumable, for MAX_WINDOWS windows;
# 4. the weights and config (no optimiser state) into models/cpu-small/.
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/env.sh
max_windows="${MAX_WINDOWS:-50000}"
selfsup-motion dataset --seeds 1-60 --duration 12 --out runs/dataset --config config/dataset.yaml --workers 2
[ -e bags/generated/heldout-1001 ] || selfsup-motion simulate --seed 1001 --duration 20 --mix --out bags/generated/heldout-1001
selfsup-motion train --config config/cpu_small.yaml --data runs/dataset --out runs/init-checkpoint \
  --heldout bags/generated/heldout-1001 --eval-every 1600 --eval-frames 12 --max-windows "$max_windows"
python - <<'PY'
from pathlib import Path
import shutil
from selfsup_motion_ros.training.checkpoint import load_checkpoint, save_checkpoint
trained = load_checkpoint("runs/init-checkpoint/checkpoints")
target = Path("models/cpu-small")
shutil.rmtree(target, ignore_errors=True)
path = save_checkpoint(target, model_state=trained.model_state, config=trained.config, step=trained.step,
                       epoch=trained.epoch, extra={"trained_on": "runs/dataset (seeds 1-60, pseudo labels)",
                                                   "windows_seen": trained.extra.get("windows_seen"),
                                                   "from": trained.checkpoint_id})
print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB)")
PY
cp runs/init-checkpoint/curve.png models/cpu-small-curve.png 2>/dev/null || true
