#!/usr/bin/env bash
# Re-measure the committed umaze evaluation files with per-episode random streams (shipped checkpoints).
set -e
S=src/rediffuser/assets/checkpoints
R=results/maze2d
E="rediffuser eval --checkpoint $S/maze2d-umaze-quick-diffuser --env maze2d-umaze-v1 --episodes 100 --seeds 0 1 2 --no-progress"
$E --out $R/diffuser-quick-umaze-single.json
$E --multi-task --out $R/diffuser-quick-umaze-multi.json
$E --sampler ddim --sampling-steps 16 --out $R/diffuser-quick-umaze-single-ddim16.json
$E --sampler dpm++2m --sampling-steps 8 --out $R/diffuser-quick-umaze-single-dpm8.json
$E --sampler dpm++2m --sampling-steps 4 --out $R/diffuser-quick-umaze-single-dpm4.json
$E --planner rediffuser --confidence $S/maze2d-umaze-quick-confidence --sampler dpm++2m --sampling-steps 4 \
   --out $R/rediffuser-quick-umaze-single-dpm4.json
