#!/usr/bin/env bash
# A point of the probe for any value run: the experiment's quick Diffuser (DIFFUSER=... to override) planning alone
# as the nine-dataset experiment's Diffuser half (64 unguided candidates ranked by value, DPM-Solver++(2M) 5,
# Winograd), the experiment's reset states of that seed, 10 episodes, one pinned core:
#   bash results/locomotion/probes/value-steps/eval_value.sh DATASET VALUE_RUN TAG [SEED] [CORE]
# Writes results/locomotion/probes/value-steps/DATASET-TAG-seedSEED.json (and .png), which paired.py --tag TAG pairs
# episode by episode with the Diffuser half of ../../experiment-quick/DATASET/seedSEED.json (the 10k-step value).
set -euo pipefail
cd "$(dirname "$0")/../../../.."
dataset=$1 value=$2 tag=$3 seed=${4:-0} core=${5:-0}
diffuser=${DIFFUSER:-runs/$dataset-quick-diffuser}
OMP_NUM_THREADS=1 taskset -c "$core" rediffuser eval --checkpoint "$diffuser" --value "$value" \
  --planner diffuser --env "$dataset" --seeds "$seed" --episodes 10 --candidates 64 --sampler dpm++2m \
  --sampling-steps 5 --conv winograd --guide-scale 0 --no-progress \
  --out "results/locomotion/probes/value-steps/$dataset-$tag-seed$seed.json"
