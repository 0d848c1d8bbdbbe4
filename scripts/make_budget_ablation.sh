#!/usr/bin/env bash
# The ladder's oracle row and the paper's Table 2 / 3 terms at the shipped checkpoint's budget (docs/results.md,
# "At the shipped budget"): every row is the shipped checkpoint's last stage (12,000 windows on its schedule, from
# its stage-3 checkpoint, 77,200 windows seen) with one change, so each sees the shipped 89,200 windows and differs
# from the product only in its last 12,000. Two rows at a time, one thread each; then one evaluation on the held-out
# scenes against the shipped checkpoint (paired per-frame bootstrap).
#   INIT  the stage-3 checkpoint (make init-checkpoint's runs/init-checkpoint-cells)
#   DATA  the training data set of the last stage (make init-checkpoint's runs/dataset)
#   ROWS  which rows, from: oracle mc no-temporal plain no-registration l1
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/env.sh
init="${INIT:-runs/init-checkpoint-cells/checkpoints}"
data="${DATA:-runs/dataset}"
read -r -a rows <<< "${ROWS:-oracle mc no-temporal plain no-registration l1}"
common=(--config config/cpu_small.yaml --data "$data" --init "$init" --set train.lr=0.0005 --set train.lr_step_epochs=2
        --epochs 4 --max-windows 12000 --set train.num_threads=1)
change() {
  case "$1" in
    oracle) echo "--set train.labels=oracle" ;;                                       # ladder (b)
    mc) echo "--set loss.rigidity_weight=0" ;;                                        # Table 2 exp. 3
    no-temporal) echo "--set loss.temporal_weight=0" ;;                               # Table 3
    plain) echo "--set loss.masked_chamfer=false --set loss.rigidity_weight=0" ;;     # Table 2 exp. 1
    no-registration) echo "--set loss.registration_weight=0" ;;                       # the paper's losses alone
    l1) echo "--set loss.chamfer_form=forward_l1" ;;                                  # ladder (d)
    *) echo "unknown row $1" >&2; return 2 ;;
  esac
}
for row in "${rows[@]}"; do change "$row" > /dev/null; done
train_row() {
  # shellcheck disable=SC2046  # the change is a list of words
  selfsup-motion train "${common[@]}" $(change "$1") --out "runs/budget/$1" > "runs/budget/$1.log" 2>&1
}
mkdir -p runs/budget
for ((i = 0; i < ${#rows[@]}; i += 2)); do
  pids=()
  for row in "${rows[@]:i:2}"; do train_row "$row" & pids+=($!); done
  for pid in "${pids[@]}"; do wait "$pid"; done  # a failed row stops the script (its log names why)
done
checkpoints=(--checkpoint models/cpu-small)
for row in "${rows[@]}"; do checkpoints+=(--checkpoint "runs/budget/$row/checkpoints"); done
for seed in 1001 1002 1003 1004; do
  bag="bags/generated/heldout-$seed"
  [ -e "$bag" ] || selfsup-motion simulate --seed "$seed" --duration 20 --mix --out "$bag"
done
selfsup-motion eval bags/generated/heldout-100[1-4] "${checkpoints[@]}" --name shipped "${rows[@]}" --pictures 0 \
  --out runs/budget/eval
