#!/usr/bin/env bash
# Score against training steps of a KUKA Diffuser: extend the run in $RUN to each step count, keep a planning copy
# of that checkpoint, and evaluate it (Diffuser, DDIM 10, 1 sample per plan, 3 x 20 episodes).
#
#   bash results/kuka/curve/run_curve.sh 18000 24000 ...   (one core: OMP_NUM_THREADS=1 taskset -c 0 ...)
#
# Defaults: the quick preset's run on the 4,000-demonstration set (made by `rediffuser experiment kuka --preset
# quick`), results here as diffuser-quick-stepN-ddim10.json. Another model, e.g. the width-64 probe on the named
# 12,000-demonstration set:
#
#   CURVE_RUN=runs/kuka-stacking-quick-dim64-diffuser CURVE_DATA=kuka-stacking CURVE_SET="model.dim=64" \
#       CURVE_OUT=results/kuka/curve-dim64 CURVE_TAG=diffuser-quick-dim64 bash results/kuka/curve/run_curve.sh 4000 ...
#
# Paths are relative to the repository root; CURVE_SET is a space-separated list of section.field=value overrides
# (each without spaces).
set -euo pipefail
cd "$(dirname "$0")/../../.."
RUN=${CURVE_RUN:-runs/kuka-stacking-4000-quick-diffuser}
DATA=${CURVE_DATA:-${REDIFFUSER_DATA:-$HOME/.cache/rediffuser/datasets}/kuka-stacking-n4000-s0.hdf5}
OUT=${CURVE_OUT:-results/kuka/curve}
TAG=${CURVE_TAG:-diffuser-quick}
read -r -a overrides <<< "${CURVE_SET:-}"
sets=()
for override in ${overrides[@]+"${overrides[@]}"}; do sets+=(--set "$override"); done
mkdir -p "$OUT"
for steps in "$@"; do
    rediffuser train diffuser --dataset "$DATA" --task kuka --preset quick ${sets[@]+"${sets[@]}"} --steps "$steps" \
        --out "$RUN" --no-progress
    rediffuser export --checkpoint "$RUN" --out "runs/kuka-curve/$(basename "$RUN")-step$steps"
    rediffuser eval --checkpoint "runs/kuka-curve/$(basename "$RUN")-step$steps" --env kuka-stacking-v0 \
        --episodes 20 --seeds 0 1 2 --sampler ddim --sampling-steps 10 --no-progress --no-plot \
        --out "$OUT/$TAG-step$steps-ddim10.json"
done
