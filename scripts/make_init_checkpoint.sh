#!/usr/bin/env bash
# Make models/cpu-small/: the shipped default checkpoint, learned without labels.
# 1. the training data set: 60 synthetic scenes of 12 s with the scene mix (seeds 1-60, never the held-out 101-104
#    or 1001+), labelled with pseudo labels (config/dataset.yaml; resumable: rerun after an interruption);
# 2. a held-out bag of a seed nobody trains on, for the training curve;
# 3. self-supervised training on the pseudo labels (config/cpu_small.yaml), resumable, in two stages: the motion
#    model alone for STAGE1_WINDOWS windows (no state head, pseudo masks as labelled), then the motion-state head
#    joins and the clusters registered still become static, until MAX_WINDOWS windows in all;
# 4. the weights and config (no optimiser state) into models/cpu-small/.
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/env.sh
max_windows="${MAX_WINDOWS:-65200}"
stage1_windows="${STAGE1_WINDOWS:-35200}"
if [ "$max_windows" -le "$stage1_windows" ]; then
  echo "MAX_WINDOWS ($max_windows) must exceed STAGE1_WINDOWS ($stage1_windows)" >&2; exit 2
fi
selfsup-motion dataset --seeds 1-60 --duration 12 --out runs/dataset --config config/dataset.yaml --workers 2
[ -e bags/generated/heldout-1001 ] || selfsup-motion simulate --seed 1001 --duration 20 --mix --out bags/generated/heldout-1001
curve=(--heldout bags/generated/heldout-1001 --eval-every 1600 --eval-frames 12)
selfsup-motion train --config config/cpu_small.yaml --data runs/dataset --out runs/init-checkpoint "${curve[@]}" \
  --set model.motion_state=false --set loss.state_weight=0 --set loss.registration.still_mps=0 \
  --max-windows "$stage1_windows"
selfsup-motion train --config config/cpu_small.yaml --data runs/dataset --out runs/init-checkpoint-state "${curve[@]}" \
  --init runs/init-checkpoint/checkpoints --set train.lr=0.001 --max-windows "$((max_windows - stage1_windows))"
python - <<'PY'
from pathlib import Path
import shutil
from selfsup_motion_ros.training.checkpoint import load_checkpoint, save_checkpoint
motion = load_checkpoint("runs/init-checkpoint/checkpoints")
trained = load_checkpoint("runs/init-checkpoint-state/checkpoints")
target = Path("models/cpu-small")
shutil.rmtree(target, ignore_errors=True)
path = save_checkpoint(target, model_state=trained.model_state, config=trained.config, step=trained.step,
                       epoch=trained.epoch, extra={"trained_on": "runs/dataset (seeds 1-60, pseudo labels)",
                                                   "windows_seen": motion.extra["windows_seen"]
                                                   + trained.extra["windows_seen"],
                                                   "from": [motion.checkpoint_id, trained.checkpoint_id]})
print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB)")
PY
cp runs/init-checkpoint/curve.png models/cpu-small-curve.png 2>/dev/null || true
cp runs/init-checkpoint-state/curve.png models/cpu-small-state-curve.png 2>/dev/null || true
