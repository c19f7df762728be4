#!/usr/bin/env bash
# Issue 13: does a wider quick Diffuser close the gap? Width 32 (the paper preset's) instead of the quick preset's
# 16, everything else the quick preset's (40k steps of batch 128), trained in runs/DATASET-quick-dim32-diffuser:
#   OMP_NUM_THREADS=1 taskset -c CORE rediffuser train diffuser --dataset DATASET --preset quick \
#     --set model.dim=32 --out runs/DATASET-quick-dim32-diffuser        # about 5 steps/s on one AMD EPYC core
# A point: the planning copy of that run's latest checkpoint, planned with the Diffuser planner alone as the
# nine-dataset experiment's Diffuser half (its quick value model `runs/DATASET-quick-value`, trained for the width-16
# Diffuser on the same data and normalizer; 64 unguided candidates ranked by value, DPM-Solver++(2M) 5, Winograd),
# one seed x 10 episodes (the experiment's reset states of that seed), one pinned core, one BLAS thread:
#   bash results/locomotion/probes/width32/run_point.sh DATASET [SEED] [CORE]
# Writes results/locomotion/probes/width32/DATASET-stepSTEP-seedSEED.json (and .png); compare with the Diffuser half
# of ../../experiment-quick/DATASET/seedSEED.json (width 16, 40k steps, the same planner, value and reset states).
set -euo pipefail
cd "$(dirname "$0")/../../../.."
dataset=$1 seed=${2:-0} core=${3:-0}
export OMP_NUM_THREADS=1
run=runs/$dataset-quick-dim32-diffuser
# export first and read the step from the copy: the trainer may save a newer checkpoint meanwhile
mkdir -p runs/width32-probe
tmp=runs/width32-probe/$dataset-export.tmp
rm -rf "$tmp" && rediffuser export --checkpoint "$run" --out "$tmp"
step=$(python3 -c "import json,sys; print(json.load(open(sys.argv[1]))['step'])" "$tmp/meta.json")
copy=runs/width32-probe/$dataset-step$step
if [ -d "$copy" ]; then rm -rf "$tmp"; else mv "$tmp" "$copy"; fi
taskset -c "$core" rediffuser eval --checkpoint "$copy" --value "runs/$dataset-quick-value" \
  --planner diffuser --env "$dataset" --seeds "$seed" --episodes 10 --candidates 64 --sampler dpm++2m \
  --sampling-steps 5 --conv winograd --guide-scale 0 --no-progress \
  --out "results/locomotion/probes/width32/$dataset-step$step-seed$seed.json"
