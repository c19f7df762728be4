#!/usr/bin/env bash
# Issue 16: the Maze2D experiment on the shipped quick umaze and medium models with 5 seeds x 100 paired episodes,
# single and multi task, DDIM 16 (as the committed 3-seed runs). The experiment uses the shipped Diffuser of each
# maze (and the shipped confidence model when the decisions it collects are the ones that model was trained on), so
# nothing is trained when the decisions match; a finished (seed, mode) is reused, an interrupted run resumes.
# Usage: bash results/maze2d/rerun-5-seeds-2026-12-24.sh CORE   (one pinned core, one BLAS thread)
set -euo pipefail
cd "$(dirname "$0")/../.."
core=${1:-0}
export OMP_NUM_THREADS=1
for maze in umaze medium; do
  taskset -c "$core" rediffuser experiment maze2d --preset quick --mazes "$maze" --sampler ddim --sampling-steps 16 \
    --seeds 0 1 2 3 4 --out "results/maze2d/experiment-quick-$maze" --runs runs --no-progress
done
