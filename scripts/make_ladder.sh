#!/usr/bin/env bash
# The learning ladder (docs/results.md, "Where the signal is lost"): the same model, data set and budget for
#   (a) supervised on ground truth, (b) self-supervised with oracle labels, (c) self-supervised with the pseudo
#   labels (the product, the paper's symmetric squared Chamfer), (d) (c) with the original code's one-directional
#   L1 Chamfer.
# Each run writes its held-out curve (OUT/<rung>/curve.jsonl, .png); BUDGET windows each (a run resumes where it
# stopped, so a larger BUDGET later trains on). Two rungs at a time, one thread each.
#   DATA  the training data set (default runs/dataset)   OUT  the runs' directory (default runs/ladder)
#   EVAL_EVERY  windows between the curve's held-out points (default 800)
#   PICTURE  the curves' PNG (default docs/results/ladder.png)
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/env.sh
budget="${BUDGET:-3200}"
heldout="${HELDOUT:-bags/generated/heldout-1001}"
data="${DATA:-runs/dataset}"
out="${OUT:-runs/ladder}"
[ -e "$heldout" ] || selfsup-motion simulate --seed 1001 --duration 20 --mix --out "$heldout"
common=(--config config/cpu_small.yaml --data "$data" --heldout "$heldout" --eval-every "${EVAL_EVERY:-800}"
        --eval-frames 12 --max-windows "$budget" --set train.num_threads=1)
change() {
  case "$1" in
    supervised) echo "--mode supervised --set train.moving_weight=10" ;;
    oracle) echo "--set train.labels=oracle" ;;
    pseudo) echo "" ;;
    forward_l1) echo "--set loss.chamfer_form=forward_l1" ;;
    *) echo "unknown rung $1" >&2; return 2 ;;
  esac
}
read -r -a rungs <<< "${RUNGS:-supervised oracle pseudo forward_l1}"
for rung in "${rungs[@]}"; do change "$rung" > /dev/null; done
mkdir -p "$out"
train_rung() {
  # shellcheck disable=SC2046  # the change is a list of words
  selfsup-motion train "${common[@]}" $(change "$1") --out "$out/$1" > "$out/$1.log" 2>&1
}
for ((i = 0; i < ${#rungs[@]}; i += 2)); do
  pids=()
  for rung in "${rungs[@]:i:2}"; do train_rung "$rung" & pids+=($!); done
  for pid in "${pids[@]}"; do wait "$pid"; done  # a failed rung stops the script (its log names why)
done
# The table at the budget and the curves, for docs/results.md. The product's row is its own rung when it was run
# (RUNGS includes pseudo), else the shipped checkpoint's training run (runs/init-checkpoint, the same config).
python - "$budget" "$out" "${PICTURE:-docs/results/ladder.png}" <<'PY'
import sys
from pathlib import Path
from selfsup_motion_ros.evaluation.curve import ladder_rows, plot_ladder
budget, out, picture = int(sys.argv[1]), sys.argv[2], sys.argv[3]
runs = {"(a) supervised": f"{out}/supervised", "(b) oracle labels": f"{out}/oracle",
        "(c) pseudo labels (the product)": f"{out}/pseudo", "(d) pseudo, one-directional L1": f"{out}/forward_l1"}
if not Path(out, "pseudo", "curve.jsonl").is_file():
    runs["(c) pseudo labels (the product)"] = "runs/init-checkpoint"
curves = {name: f"{d}/curve.jsonl" for name, d in runs.items() if Path(d, "curve.jsonl").is_file()}
table, _ = ladder_rows(curves, windows_seen=budget)
Path(out, "ladder.md").write_text(table + "\n")
Path(picture).parent.mkdir(parents=True, exist_ok=True)
print(table)
print(plot_ladder(curves, picture))
PY
