#!/usr/bin/env bash
# The shipped quick medium models (issue 16): the Diffuser is the medium curve's 40k-step checkpoint
# (results/maze2d/curve/medium/checkpoint-latest at STEP 40000, trained by run_curve.sh with PRECISION=bf16; DDIM 16:
# 108.1 on 1 x 100 episodes); the confidence model is trained here exactly as `rediffuser experiment maze2d --preset
# quick --sampler ddim --sampling-steps 16` trains it (8,192 decisions, 16 per condition, DDIM 16, seed 12345; the
# quick confidence preset). Then both are copied into the package and checked with quickstart.
# Usage: bash results/maze2d/ship-medium-2026-12-18.sh DIFFUSER_COPY   (one core: OMP_NUM_THREADS=1 taskset -c 0)
set -euo pipefail
D=$1
A=src/rediffuser/assets/checkpoints
rediffuser decisions collect --checkpoint "$D" --n 8192 --samples-per-condition 16 --sampler ddim --sampling-steps 16 \
    --seed 12345 --no-progress --out runs/maze2d-medium-decisions-8192.safetensors
rediffuser train confidence --decisions runs/maze2d-medium-decisions-8192.safetensors --preset quick --diffuser "$D" \
    --no-progress --out runs/maze2d-medium-quick-confidence
rm -rf "$A/maze2d-medium-quick-diffuser" "$A/maze2d-medium-quick-confidence"
rediffuser export --checkpoint "$D" --out "$A/maze2d-medium-quick-diffuser"
rediffuser export --checkpoint runs/maze2d-medium-quick-confidence --out "$A/maze2d-medium-quick-confidence"
