#!/usr/bin/env bash
# Quality of the Winograd F(4, 5) convolutions (issue 11): the committed umaze evaluations re-run with --conv
# winograd, same shipped checkpoints, seeds and episodes (per-episode random streams), so every episode is paired
# with the direct-convolution file of the same name without "-winograd".
set -e
S=src/rediffuser/assets/checkpoints
R=results/maze2d
E="rediffuser eval --checkpoint $S/maze2d-umaze-quick-diffuser --env maze2d-umaze-v1 --episodes 100 --seeds 0 1 2 --no-progress --conv winograd"
$E --out $R/diffuser-quick-umaze-single-winograd.json
$E --sampler dpm++2m --sampling-steps 4 --out $R/diffuser-quick-umaze-single-dpm4-winograd.json
$E --planner rediffuser --confidence $S/maze2d-umaze-quick-confidence --sampler dpm++2m --sampling-steps 4 \
   --out $R/rediffuser-quick-umaze-single-dpm4-winograd.json
