#!/usr/bin/env bash
# The quick Diffuser trained from scratch on the windows of episodes of at least MIN steps only (the warm start of
# run_long.sh, without the 40k steps on every window first): the quick preset's own steps (40k of batch 128), the
# normalizer fitted on every step, so the experiment's own 10k value pairs with it. Evaluated exactly as the
# experiment's Diffuser half (64 unguided candidates ranked by value, DPM-Solver++(2M) 5, Winograd, the
# experiment's reset states, 10 episodes per seed), one pinned core:
#   bash results/locomotion/probes/long-episodes/run_scratch.sh DATASET MIN CORE SEED...
# Writes DATASET-scratch-min-MIN-seedS.json here (tag scratch-min-MIN for ../value-steps/paired.py --points).
# The training resumes where it stopped (the run folder keeps its trainer state); finished seeds are skipped.
set -euo pipefail
cd "$(dirname "$0")/../../../.."
. .venv/bin/activate
dataset=$1 min=$2 core=$3
shift 3
here=results/locomotion/probes/long-episodes
tag=scratch-min-$min
run=runs/$dataset-quick-diffuser-$tag
OMP_NUM_THREADS=1 taskset -c "$core" rediffuser train diffuser --dataset "$dataset" --preset quick \
  --set "data.min_episode_length=$min" --out "$run" --no-progress
for seed in "$@"; do
  bash results/locomotion/probes/eval_diffuser_half.sh "$run" "$dataset" "$core" "$seed" "$here/$dataset-$tag-seed$seed.json"
done
