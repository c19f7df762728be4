#!/usr/bin/env bash
# Issue 13: the quick preset's paired experiment on hopper-medium-replay-v2 with value guidance at scale 0.1, the
# probe's setting (probes/guided/: 43.9 and 39.1 against 20.0 and 23.8 unguided on seeds 0 and 1). The nine-dataset
# experiment's Diffuser and value of the dataset (runs/, restored from wip/ by wip/restore.sh); the guided
# historical decisions and their confidence model are its own (runs/hopper-medium-replay-v2-quick-confidence-
# guide-0.1-reference-preset). Resumable: a finished seed is reused, an interrupted one resumes from the planner it
# was running. Measured on one AMD EPYC core (2026-12-24): 16 minutes for the decisions and the confidence model,
# then about 25 per planner and seed.
# Usage: bash results/locomotion/run-experiment-quick-guided.sh CORE   (one pinned core, one BLAS thread)
set -euo pipefail
cd "$(dirname "$0")/../.."
core=${1:-0}
export OMP_NUM_THREADS=1
taskset -c "$core" rediffuser experiment locomotion --preset quick --datasets hopper-medium-replay-v2 \
  --guide-scale 0.1 --runs runs --out results/locomotion/experiment-quick-guided --no-progress
