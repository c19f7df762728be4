#!/usr/bin/env bash
# Does more Diffuser training lift a dataset far below BC? The experiment's quick Diffuser (40k steps of batch 128)
# trained STEPS more (a warm start, fresh optimizer: the saved runs keep no trainer state), then evaluated exactly
# as the experiment's Diffuser half (its own 10k value, 64 unguided candidates, DPM-Solver++(2M) 5, Winograd,
# 10 episodes, the experiment's reset states) on the given seeds, one pinned core:
#   bash results/locomotion/probes/diffuser-steps/run_plus.sh DATASET STEPS CORE SEED...
# Writes DATASET-diffuser-plusSTEPS-seedS.json here (tag diffuser-plusSTEPS for ../value-steps/paired.py --points).
set -euo pipefail
cd "$(dirname "$0")/../../../.."
. .venv/bin/activate
dataset=$1 steps=$2 core=$3
shift 3
here=results/locomotion/probes/diffuser-steps
tag=diffuser-plus$((steps / 1000))k
run=runs/$dataset-quick-$tag
[ -e "$run/checkpoint/meta.json" ] && [ "$(python -c "import json;print(json.load(open('$run/checkpoint/meta.json'))['step'])")" = "$steps" ] ||
  OMP_NUM_THREADS=1 taskset -c "$core" rediffuser train diffuser --dataset "$dataset" --preset quick \
    --steps "$steps" --init-from "runs/$dataset-quick-diffuser" --out "$run" --no-progress
for seed in "$@"; do
  bash results/locomotion/probes/eval_diffuser_half.sh "$run" "$dataset" "$core" "$seed" "$here/$dataset-$tag-seed$seed.json"
done
