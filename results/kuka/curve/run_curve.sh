#!/usr/bin/env bash
# Score against training steps for the quick KUKA Diffuser: extend the run in
# runs/kuka-stacking-4000-quick-diffuser (made by `rediffuser experiment kuka --preset quick`) to each step count,
# keep a planning copy of that checkpoint, and evaluate it (Diffuser, DDIM 10, 1 sample per plan, 3 x 20 episodes).
# Usage: bash results/kuka/curve/run_curve.sh 18000 24000 ...   (one core: OMP_NUM_THREADS=1 taskset -c 0 ...)
set -euo pipefail
RUN=runs/kuka-stacking-4000-quick-diffuser
DATA=${REDIFFUSER_DATA:-$HOME/.cache/rediffuser/datasets}/kuka-stacking-n4000-s0.hdf5
for steps in "$@"; do
    rediffuser train diffuser --dataset "$DATA" --task kuka --preset quick --steps "$steps" --out "$RUN" --no-progress
    rediffuser export --checkpoint "$RUN" --out "runs/kuka-curve/step$steps"
    rediffuser eval --checkpoint "runs/kuka-curve/step$steps" --env kuka-stacking-v0 --episodes 20 --seeds 0 1 2 \
        --sampler ddim --sampling-steps 10 --no-progress --no-plot \
        --out "results/kuka/curve/diffuser-quick-step$steps-ddim10.json"
done
