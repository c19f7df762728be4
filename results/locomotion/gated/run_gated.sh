#!/usr/bin/env bash
# Confidence-gated execution on hopper-medium-v2 (issue 14, "beyond the paper" b): score against compute per
# step. The shipped quick Diffuser / value / confidence, ReDiffuser's value-embedded planner with the dataset's
# published settings (64 value-guided candidates, top 2, scaling 0.4), DPM-Solver++(2M) 5 model calls; each
# plan's first action always runs, then up to K - 1 more: open-loop (no gate) or only while the confidence of the
# rest of the plan, re-scored from the state reached, stays at or above the threshold.
# The files in this folder were made with the models shipped before 2026-12-18 (20k-step Diffuser, guided,
# thresholds: quartiles of that confidence model's executed decisions in experiment-quick-20k: 25th -2900, median
# -2260, 75th -1640). The current shipped models (40k-step Diffuser, unguided, their own confidence model) write to
# ../gated-40k/ with their own quartiles (ReDiffuser's executed decisions in experiment-quick-40k, seed 0: 25th
# -3140, median -2580, 75th -2160):  OUT=results/locomotion/gated-40k bash results/locomotion/gated/run_gated.sh 0
# Cheapest settings first; `python results/locomotion/gated/summarize.py [FOLDER EXPERIMENT]` tabulates them.
# Usage: bash results/locomotion/gated/run_gated.sh SEED   (one core: OMP_NUM_THREADS=1 taskset -c 0 ...)
set -euo pipefail
SEED=${1:-0}
A=src/rediffuser/assets/checkpoints
OUT=${OUT:-results/locomotion/gated-40k}
if [ "$OUT" = results/locomotion/gated ]; then
    echo "results/locomotion/gated holds the former shipped models' runs; use another OUT" >&2; exit 2
fi
mkdir -p "$OUT"
E="rediffuser eval --checkpoint $A/hopper-medium-quick-diffuser --value $A/hopper-medium-quick-value
   --confidence $A/hopper-medium-quick-confidence --planner rediffuser --env hopper-medium-v2 --guide-scale 0
   --seeds $SEED --episodes 10 --sampler dpm++2m --sampling-steps 5 --no-progress --no-plot"
LOW=3140 MID=2580 HIGH=2160
run() {  # name, extra options: skip files that exist
    local file="$OUT/seed$SEED-$1.json"; shift
    if [ -f "$file" ]; then echo "have $file"; return; fi
    echo "$(date +%T) $file"; $E "$@" --out "$file"
}
run k8-gate-$MID --execute-actions 8 --gate-confidence -$MID
run k8 --execute-actions 8
run k4 --execute-actions 4
run k8-gate-$HIGH --execute-actions 8 --gate-confidence -$HIGH
run k2 --execute-actions 2
run k8-gate-$LOW --execute-actions 8 --gate-confidence -$LOW
run k1  # the most expensive; summarize.py also takes K = 1 from the experiment folder
