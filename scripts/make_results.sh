#!/usr/bin/env bash
# Make docs/results.md: every ablation variant trained on the training scenes, evaluated on held-out ones.
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/env.sh
duration="${DURATION:-20}"
train=(); heldout=()
for seed in 1 2 3; do
  bag="bags/generated/train-$seed"; [ -e "$bag" ] || selfsup-motion simulate --seed "$seed" --duration "$duration" --out "$bag"
  train+=("$bag")
done
for seed in 101 102; do
  bag="bags/generated/heldout-$seed"; [ -e "$bag" ] || selfsup-motion simulate --seed "$seed" --duration "$duration" --out "$bag"
  heldout+=("$bag")
done
selfsup-motion results --config config/results_cpu.yaml --train "${train[@]}" --heldout "${heldout[@]}" \
  --out runs/results --page docs/results.md
