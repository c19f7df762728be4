#!/usr/bin/env bash
# The shipped quick medium models (issue 16): the Diffuser is the medium curve's 40k-step checkpoint
# (results/maze2d/curve/medium/checkpoint-latest at STEP 40000, trained by run_curve.sh with PRECISION=bf16; DDIM 16:
# 108.1 on 1 x 100 episodes), shipped with its confidence model by ship.sh (the same commands this script ran).
# Usage: bash results/maze2d/ship-medium-2026-12-18.sh DIFFUSER_COPY   (one core: OMP_NUM_THREADS=1 taskset -c 0)
set -euo pipefail
exec bash results/maze2d/ship.sh medium "$1"
