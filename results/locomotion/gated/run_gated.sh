#!/usr/bin/env bash
# Confidence-gated execution on hopper-medium-v2 (issue 14, "beyond the paper" b): score against compute per
# step. The shipped quick Diffuser / value / confidence, ReDiffuser's value-embedded planner with the dataset's
# published settings (64 value-guided candidates, top 2, scaling 0.4), DPM-Solver++(2M) 5 model calls; each
# plan's first action always runs, then up to K - 1 more: open-loop (no gate) or only while the confidence of the
# rest of the plan, re-scored from the state reached, stays at or above the threshold.
# Thresholds: quartiles of the executed decisions' confidence in experiment-quick (25th -2900, median -2260,
# 75th -1640). Cheapest settings first; `python results/locomotion/gated/summarize.py` tabulates what exists.
# Usage: bash results/locomotion/gated/run_gated.sh SEED   (one core: OMP_NUM_THREADS=1 taskset -c 0 ...)
set -euo pipefail
SEED=${1:-0}
A=src/rediffuser/assets/checkpoints
OUT=results/locomotion/gated
E="rediffuser eval --checkpoint $A/hopper-medium-quick-diffuser --value $A/hopper-medium-quick-value
   --confidence $A/hopper-medium-quick-confidence --planner rediffuser --env hopper-medium-v2
   --seeds $SEED --episodes 10 --sampler dpm++2m --sampling-steps 5 --no-progress --no-plot"
run() {  # name, extra options: skip files that exist
    local file="$OUT/seed$SEED-$1.json"; shift
    if [ -f "$file" ]; then echo "have $file"; return; fi
    echo "$(date +%T) $file"; $E "$@" --out "$file"
}
run k8-gate-2260 --execute-actions 8 --gate-confidence -2260
run k8 --execute-actions 8
run k4 --execute-actions 4
run k8-gate-1640 --execute-actions 8 --gate-confidence -1640
run k2 --execute-actions 2
run k8-gate-2900 --execute-actions 8 --gate-confidence -2900
run k1  # the most expensive; summarize.py also takes K = 1 from ../experiment-quick
