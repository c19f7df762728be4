#!/usr/bin/env bash
# How much of a point is the value model's own luck? The quick value trained afresh exactly as the nine-dataset
# experiment's (preset quick: 10k steps of batch 128, paired with its Diffuser) but with training seed SEED, then
# eval_value.sh for evaluation seeds 0 1 2 (a seed whose result exists is skipped; the run resumes if interrupted):
#   bash results/locomotion/probes/value-steps/run_value_seed.sh DATASET SEED CORE
# Writes DATASET-value-seedSEED-seedS.json here (tag value-seedSEED for paired.py).
set -euo pipefail
cd "$(dirname "$0")/../../../.."
dataset=$1 value_seed=$2 core=${3:-0}
here=results/locomotion/probes/value-steps
tag=value-seed$value_seed
diffuser=${DIFFUSER:-runs/$dataset-quick-diffuser}
OMP_NUM_THREADS=1 taskset -c "$core" rediffuser train value --dataset "$dataset" --preset quick --seed "$value_seed" \
  --diffuser "$diffuser" --out "runs/$dataset-quick-$tag" --no-progress
for seed in 0 1 2; do
  [ -e "$here/$dataset-$tag-seed$seed.json" ] || bash "$here/eval_value.sh" "$dataset" "runs/$dataset-quick-$tag" "$tag" "$seed" "$core"
done
