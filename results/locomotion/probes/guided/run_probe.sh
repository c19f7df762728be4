#!/usr/bin/env bash
# Value guidance at a small scale on one dataset's quick models (the nine-dataset experiment's Diffuser and value,
# `results/locomotion/wip/`, restored into runs/ by `wip/restore.sh`): the Diffuser planner alone, one seed x 10
# episodes (the experiment's reset states of that seed), 64 candidates, DPM-Solver++(2M) 5, Winograd, the
# dataset's published guide steps and t_stopgrad, on one pinned core with one BLAS thread.
#   bash results/locomotion/probes/guided/run_probe.sh DATASET SCALE [SEED] [CORE]
# Writes results/locomotion/probes/guided/DATASET-scale-SCALE-seedSEED.json (and .png); compare with the unguided
# Diffuser half of ../../experiment-quick/DATASET/seedSEED.json (the same planner with --guide-scale 0).
set -euo pipefail
cd "$(dirname "$0")/../../../.."
dataset=$1 scale=$2 seed=${3:-0} core=${4:-0}
export OMP_NUM_THREADS=1
diffuser=runs/$dataset-quick-diffuser  # hopper-medium: the package ships the preset's Diffuser
[ -d "$diffuser" ] || diffuser=shipped:${dataset%-v2}-quick-diffuser
taskset -c "$core" rediffuser eval --checkpoint "$diffuser" --value "runs/$dataset-quick-value" \
  --planner diffuser --env "$dataset" --seeds "$seed" --episodes 10 --candidates 64 --sampler dpm++2m \
  --sampling-steps 5 --conv winograd --guide-scale "$scale" --no-progress \
  --out "results/locomotion/probes/guided/$dataset-scale-$scale-seed$seed.json"
