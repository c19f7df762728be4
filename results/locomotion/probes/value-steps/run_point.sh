#!/usr/bin/env bash
# Issue 13: does a longer-trained value model close the gap? The quick value models stop at 10k steps of batch 128
# with their loss still falling (the paper's: 200k of batch 32); on the mixture datasets (medium-replay,
# medium-expert) the Diffuser's 64 candidates span good and bad behaviour and the value alone picks among them.
# Train: the quick value, warm-started from the nine-dataset experiment's 10k-step one, STEPS more steps (same
# preset: batch 128, lr 2e-4, EMA), paired with the same width-16 quick Diffuser:
#   OMP_NUM_THREADS=1 taskset -c CORE rediffuser train value --dataset DATASET --preset quick \
#     --init-from runs/DATASET-quick-value --steps STEPS --diffuser runs/DATASET-quick-diffuser \
#     --out runs/DATASET-quick-value-plus$((STEPS / 1000))k
# A point: the Diffuser planner alone as the experiment's Diffuser half (64 unguided candidates ranked by value,
# DPM-Solver++(2M) 5, Winograd), the experiment's reset states of that seed, 10 episodes, one pinned core:
#   bash results/locomotion/probes/value-steps/run_point.sh DATASET STEPS [SEED] [CORE]
# DIFFUSER=shipped:NAME for a dataset whose experiment Diffuser ships (hopper-medium-v2:
# shipped:hopper-medium-quick-diffuser).
# Writes results/locomotion/probes/value-steps/DATASET-value-plusSTEPSk-seedSEED.json (and .png); every episode is
# paired with the Diffuser half of ../../experiment-quick/DATASET/seedSEED.json (the 10k-step value).
set -euo pipefail
cd "$(dirname "$0")/../../../.."
dataset=$1 steps=$2 seed=${3:-0} core=${4:-0}
export OMP_NUM_THREADS=1
value=runs/$dataset-quick-value-plus$((steps / 1000))k
diffuser=${DIFFUSER:-runs/$dataset-quick-diffuser}
taskset -c "$core" rediffuser eval --checkpoint "$diffuser" --value "$value" \
  --planner diffuser --env "$dataset" --seeds "$seed" --episodes 10 --candidates 64 --sampler dpm++2m \
  --sampling-steps 5 --conv winograd --guide-scale 0 --no-progress \
  --out "results/locomotion/probes/value-steps/$dataset-value-plus$((steps / 1000))k-seed$seed.json"
