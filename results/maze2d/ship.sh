#!/usr/bin/env bash
# Ship the quick models of one maze (issue 16): the Diffuser copy given (a curve checkpoint, say
# results/maze2d/curve/MAZE/checkpoint-latest) and a confidence model trained here exactly as `rediffuser experiment
# maze2d --preset quick --sampler ddim --sampling-steps 16` trains it (8,192 decisions, 16 per condition, DDIM 16,
# seed 12345; the quick confidence preset). Both are exported into the package; check them with
# `rediffuser quickstart --maze MAZE`. Medium: about 25 minutes on one core.
# Usage: bash results/maze2d/ship.sh MAZE DIFFUSER_COPY   (one core: OMP_NUM_THREADS=1 taskset -c 0)
set -euo pipefail
MAZE=$1
D=$2
A=src/rediffuser/assets/checkpoints
rediffuser decisions collect --checkpoint "$D" --n 8192 --samples-per-condition 16 --sampler ddim --sampling-steps 16 \
    --seed 12345 --no-progress --out "runs/maze2d-$MAZE-decisions-8192.safetensors"
rediffuser train confidence --decisions "runs/maze2d-$MAZE-decisions-8192.safetensors" --preset quick --diffuser "$D" \
    --no-progress --out "runs/maze2d-$MAZE-quick-confidence"
rm -rf "$A/maze2d-$MAZE-quick-diffuser" "$A/maze2d-$MAZE-quick-confidence"
rediffuser export --checkpoint "$D" --out "$A/maze2d-$MAZE-quick-diffuser"
rediffuser export --checkpoint "runs/maze2d-$MAZE-quick-confidence" --out "$A/maze2d-$MAZE-quick-confidence"
