#!/usr/bin/env bash
# Does a Diffuser that never saw the short (falling) episodes of a replay dataset plan better from reset states?
# The experiment's quick Diffuser (40k steps of batch 128) trained STEPS more on the windows of episodes of at least
# MIN steps only (`--set data.min_episode_length=MIN`; the normalizer is still fitted on every step, so the
# experiment's own 10k value pairs with it), a warm start with a fresh optimizer as ../diffuser-steps/run_plus.sh
# (the control: the same warm start on every window), then evaluated exactly as the experiment's Diffuser half
# (64 unguided candidates ranked by value, DPM-Solver++(2M) 5, Winograd, the experiment's reset states):
#   bash results/locomotion/probes/long-episodes/run_long.sh DATASET STEPS MIN CORE SEED...
# Writes DATASET-min-MIN-plusSTEPS-seedS.json here (tag min-MIN-plusSTEPSk for ../value-steps/paired.py --points).
set -euo pipefail
cd "$(dirname "$0")/../../../.."
. .venv/bin/activate
dataset=$1 steps=$2 min=$3 core=$4
shift 4
here=results/locomotion/probes/long-episodes
tag=min-$min-plus$((steps / 1000))k
run=runs/$dataset-quick-diffuser-$tag
[ -e "$run/checkpoint/meta.json" ] && [ "$(python -c "import json;print(json.load(open('$run/checkpoint/meta.json'))['step'])")" = "$steps" ] ||
  OMP_NUM_THREADS=1 taskset -c "$core" rediffuser train diffuser --dataset "$dataset" --preset quick \
    --steps "$steps" --init-from "runs/$dataset-quick-diffuser" --set "data.min_episode_length=$min" --out "$run" \
    --no-progress
for seed in "$@"; do
  bash results/locomotion/probes/eval_diffuser_half.sh "$run" "$dataset" "$core" "$seed" "$here/$dataset-$tag-seed$seed.json"
done
