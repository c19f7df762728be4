#!/usr/bin/env bash
# The committed umaze evaluations (shipped checkpoints, seeds 0 1 2 x 100 episodes, per-episode random streams)
# re-run with extra options, each written beside its original with "-NAME" before ".json", so that every episode
# is paired with the file of the same name without the suffix (compare with benchmarks/paired_quality.py).
# Usage: bash results/maze2d/umaze-variant.sh NAME OPTION...   e.g. winograd --conv winograd
set -e
NAME=$1; shift
S=src/rediffuser/assets/checkpoints
R=results/maze2d
E="rediffuser eval --checkpoint $S/maze2d-umaze-quick-diffuser --env maze2d-umaze-v1 --episodes 100 --seeds 0 1 2 --no-progress $*"
$E --out $R/diffuser-quick-umaze-single-$NAME.json
$E --sampler dpm++2m --sampling-steps 4 --out $R/diffuser-quick-umaze-single-dpm4-$NAME.json
$E --planner rediffuser --confidence $S/maze2d-umaze-quick-confidence --sampler dpm++2m --sampling-steps 4 \
   --out $R/rediffuser-quick-umaze-single-dpm4-$NAME.json
