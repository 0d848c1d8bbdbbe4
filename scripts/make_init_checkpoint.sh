#!/usr/bin/env bash
# Make models/cpu-small/: the shipped default checkpoint, learned without labels.
# 1. the training data set: 60 synthetic scenes of 12 s with the scene mix (seeds 1-60, never the held-out 101-104
#    or 1001+), labelled with pseudo labels (config/dataset.yaml; resumable: rerun after an interruption);
# 2. a held-out bag of a seed nobody trains on, for the training curve;
# 3. self-supervised training on the pseudo labels (config/cpu_small.yaml), resumable, in four stages: the motion
#    model alone for STAGE1_WINDOWS windows (no state head, pseudo masks as labelled), then the motion-state head
#    joins and the clusters registered still become static, until MAX_WINDOWS windows in all (these two with the
#    registration term as it was then: averaged over points, dynamic counterparts only), then STAGE3_WINDOWS more
#    with the term averaged over cells and unlabelled points as counterparts; these three with the later loss
#    frames cut to the grid (loss.target_margin 0, as their data set was labelled); then STAGE4_WINDOWS more with
#    config/cpu_small.yaml as it is (the frames as labelled, 16 m beyond the grid);
# 4. the weights and config (no optimiser state) into models/cpu-small/.
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/env.sh
max_windows="${MAX_WINDOWS:-65200}"
stage1_windows="${STAGE1_WINDOWS:-35200}"
stage3_windows="${STAGE3_WINDOWS:-12000}"
stage4_windows="${STAGE4_WINDOWS:-12000}"
if [ "$max_windows" -le "$stage1_windows" ]; then
  echo "MAX_WINDOWS ($max_windows) must exceed STAGE1_WINDOWS ($stage1_windows)" >&2; exit 2
fi
selfsup-motion dataset --seeds 1-60 --duration 12 --out runs/dataset --config config/dataset.yaml --workers 2
[ -e bags/generated/heldout-1001 ] || selfsup-motion simulate --seed 1001 --duration 20 --mix --out bags/generated/heldout-1001
curve=(--heldout bags/generated/heldout-1001 --eval-every 1600 --eval-frames 12)
on_grid=(--set loss.target_margin=0)
by_points=(--set loss.registration_average=points --set loss.registration.unlabelled_targets=false "${on_grid[@]}")
fine_tune=(--set train.lr=0.0005 --set train.lr_step_epochs=2 --epochs 4)
selfsup-motion train --config config/cpu_small.yaml --data runs/dataset --out runs/init-checkpoint "${curve[@]}" \
  --set model.motion_state=false --set loss.state_weight=0 --set loss.registration.still_mps=0 "${by_points[@]}" \
  --max-windows "$stage1_windows"
selfsup-motion train --config config/cpu_small.yaml --data runs/dataset --out runs/init-checkpoint-state "${curve[@]}" \
  --init runs/init-checkpoint/checkpoints --set train.lr=0.001 "${by_points[@]}" \
  --max-windows "$((max_windows - stage1_windows))"
selfsup-motion train --config config/cpu_small.yaml --data runs/dataset --out runs/init-checkpoint-cells \
  --init runs/init-checkpoint-state/checkpoints "${fine_tune[@]}" "${on_grid[@]}" --max-windows "$stage3_windows"
selfsup-motion train --config config/cpu_small.yaml --data runs/dataset --out runs/init-checkpoint-margin \
  --init runs/init-checkpoint-cells/checkpoints "${fine_tune[@]}" --max-windows "$stage4_windows"
python - <<'PY'
from pathlib import Path
import shutil
from selfsup_motion_ros.training.checkpoint import load_checkpoint, save_checkpoint
stages = [load_checkpoint(f"runs/{run}/checkpoints")
          for run in ("init-checkpoint", "init-checkpoint-state", "init-checkpoint-cells", "init-checkpoint-margin")]
trained = stages[-1]
target = Path("models/cpu-small")
shutil.rmtree(target, ignore_errors=True)
path = save_checkpoint(target, model_state=trained.model_state, config=trained.config, step=trained.step,
                       epoch=trained.epoch, extra={"trained_on": "runs/dataset (seeds 1-60, pseudo labels)",
                                                   "windows_seen": sum(s.extra["windows_seen"] for s in stages),
                                                   "from": [s.checkpoint_id for s in stages]})
print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB)")
PY
cp runs/init-checkpoint/curve.png models/cpu-small-curve.png 2>/dev/null || true
cp runs/init-checkpoint-state/curve.png models/cpu-small-state-curve.png 2>/dev/null || true
