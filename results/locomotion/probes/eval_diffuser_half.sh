#!/usr/bin/env bash
# One probe point evaluated exactly as the nine-dataset experiment's Diffuser half: the dataset's own 10k quick value
# (runs/DATASET-quick-value), 64 unguided candidates ranked by value, DPM-Solver++(2M) 5, Winograd, the experiment's
# reset states, 10 episodes; one pinned core. Skipped when OUT exists. Called by the probes' run_*.sh scripts:
#   bash results/locomotion/probes/eval_diffuser_half.sh RUN DATASET CORE SEED OUT
set -euo pipefail
run=$1 dataset=$2 core=$3 seed=$4 out=$5
[ -e "$out" ] ||
  OMP_NUM_THREADS=1 taskset -c "$core" rediffuser eval --checkpoint "$run" --value "runs/$dataset-quick-value" \
    --planner diffuser --env "$dataset" --seeds "$seed" --episodes 10 --candidates 64 --sampler dpm++2m \
    --sampling-steps 5 --conv winograd --guide-scale 0 --no-progress --out "$out"
