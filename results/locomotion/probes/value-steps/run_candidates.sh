#!/usr/bin/env bash
# More candidates for the value to rank: the nine-dataset experiment's quick Diffuser and 10k-step value, its
# planner settings (unguided candidates ranked by value, DPM-Solver++(2M) 5, Winograd) with N candidates per decision
# instead of 64, on the experiment's reset states of that seed, 10 episodes, one pinned core:
#   bash results/locomotion/probes/value-steps/run_candidates.sh DATASET N [SEED] [CORE]
# Writes results/locomotion/probes/value-steps/DATASET-candidatesN-seedSEED.json (and .png); `paired.py --tag
# candidatesN` pairs it with the experiment's Diffuser half (64 candidates).
set -euo pipefail
cd "$(dirname "$0")/../../../.."
dataset=$1 candidates=$2 seed=${3:-0} core=${4:-0}
export OMP_NUM_THREADS=1
taskset -c "$core" rediffuser eval --checkpoint "runs/$dataset-quick-diffuser" --value "runs/$dataset-quick-value" \
  --planner diffuser --env "$dataset" --seeds "$seed" --episodes 10 --candidates "$candidates" --sampler dpm++2m \
  --sampling-steps 5 --conv winograd --guide-scale 0 --no-progress \
  --out "results/locomotion/probes/value-steps/$dataset-candidates$candidates-seed$seed.json"
