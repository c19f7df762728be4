#!/usr/bin/env bash
# One dataset of the longer-value probe, start to end, on one pinned core (the dataset is generated on first use):
# the quick value trained 20k steps more (resumed if interrupted), then run_point.sh for seeds 0 1 2 (a seed
# whose result file exists is skipped), so the script can be re-run after an interruption:
#   bash results/locomotion/probes/value-steps/run_dataset.sh DATASET CORE
set -euo pipefail
cd "$(dirname "$0")/../../../.."
dataset=$1 core=${2:-0}
here=results/locomotion/probes/value-steps
export DIFFUSER=${DIFFUSER:-runs/$dataset-quick-diffuser}  # shipped:hopper-medium-quick-diffuser for hopper-medium-v2
export OMP_NUM_THREADS=1
taskset -c "$core" rediffuser train value --dataset "$dataset" --preset quick \
  --init-from "runs/$dataset-quick-value" --steps 20000 --diffuser "$DIFFUSER" \
  --out "runs/$dataset-quick-value-plus20k" --no-progress
for seed in 0 1 2; do
  [ -e "$here/$dataset-value-plus20k-seed$seed.json" ] || bash "$here/run_point.sh" "$dataset" 20000 "$seed" "$core"
done
