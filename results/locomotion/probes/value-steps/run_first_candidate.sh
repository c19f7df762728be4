#!/usr/bin/env bash
# The control for the value-steps probe: what the value's ranking adds at all. The same quick Diffuser and planner
# settings as run_point.sh, but one unranked candidate per decision (no value model: the sample is executed as
# drawn), on the experiment's reset states of that seed, 10 episodes, one pinned core:
#   bash results/locomotion/probes/value-steps/run_first_candidate.sh DATASET [SEED] [CORE]
# Writes results/locomotion/probes/value-steps/DATASET-first-candidate-seedSEED.json (and .png); `paired.py --tag
# first-candidate` pairs it with the experiment's Diffuser half (64 candidates ranked by the 10k-step value).
set -euo pipefail
cd "$(dirname "$0")/../../../.."
dataset=$1 seed=${2:-0} core=${3:-0}
export OMP_NUM_THREADS=1
taskset -c "$core" rediffuser eval --checkpoint "runs/$dataset-quick-diffuser" \
  --planner diffuser --env "$dataset" --seeds "$seed" --episodes 10 --candidates 1 --sampler dpm++2m \
  --sampling-steps 5 --conv winograd --no-progress \
  --out "results/locomotion/probes/value-steps/$dataset-first-candidate-seed$seed.json"
