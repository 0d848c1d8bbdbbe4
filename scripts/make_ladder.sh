#!/usr/bin/env bash
# The learning ladder (docs/results.md, "Where the signal is lost"): the same model, data set and budget for
#   (a) supervised on ground truth, (b) self-supervised with oracle labels, (c) self-supervised with the pseudo
#   labels (the product, the paper's symmetric squared Chamfer), (d) (c) with the original code's one-directional
#   L1 Chamfer.
# Each run writes its held-out curve (runs/ladder/<rung>/curve.jsonl, .png); BUDGET windows each.
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/env.sh
budget="${BUDGET:-3200}"
heldout="${HELDOUT:-bags/generated/heldout-1001}"
[ -e "$heldout" ] || selfsup-motion simulate --seed 1001 --duration 20 --mix --out "$heldout"
common=(--config config/cpu_small.yaml --data runs/dataset --heldout "$heldout" --eval-every 800 --eval-frames 12
        --max-windows "$budget")
for rung in ${RUNGS:-supervised oracle pseudo forward_l1}; do
  case "$rung" in
    supervised) extra=(--mode supervised --set train.moving_weight=10) ;;
    oracle) extra=(--set train.labels=oracle) ;;
    pseudo) extra=() ;;
    forward_l1) extra=(--set loss.chamfer_form=forward_l1) ;;
    *) echo "unknown rung $rung" >&2; exit 2 ;;
  esac
  selfsup-motion train "${common[@]}" "${extra[@]}" --out "runs/ladder/$rung"
done
# The table at the budget and the curves, for docs/results.md. The product's row is its own rung when it was run
# (RUNGS includes pseudo), else the shipped checkpoint's training run (runs/init-checkpoint, the same config).
python - "$budget" <<'PY'
import sys
from pathlib import Path
from selfsup_motion_ros.evaluation.curve import ladder_rows, plot_ladder
budget = int(sys.argv[1])
runs = {"(a) supervised": "runs/ladder/supervised", "(b) oracle labels": "runs/ladder/oracle",
        "(c) pseudo labels (the product)": "runs/ladder/pseudo", "(d) pseudo, one-directional L1": "runs/ladder/forward_l1"}
if not Path("runs/ladder/pseudo/curve.jsonl").is_file():
    runs["(c) pseudo labels (the product)"] = "runs/init-checkpoint"
curves = {name: f"{d}/curve.jsonl" for name, d in runs.items() if Path(d, "curve.jsonl").is_file()}
table, _ = ladder_rows(curves, windows_seen=budget)
Path("runs/ladder/ladder.md").write_text(table + "\n")
Path("docs/results").mkdir(parents=True, exist_ok=True)
print(table)
print(plot_ladder(curves, "docs/results/ladder.png"))
PY
