#!/usr/bin/env bash
# Score against training steps for the quick hopper-medium Diffuser (issue 13): extend a copy of the quick run
# (runs/hopper-medium-v2-quick-diffuser, 20k steps, the shipped model) to each step count, keep a planning copy of
# that checkpoint, and evaluate it on 1 seed x 10 episodes: value-guided (the dataset's published guide settings,
# the shipped quick value model) and value-ranked without guidance (--guide-scale 0), DPM-Solver++(2M) 5 steps,
# 64 candidates, replanning at every step.
# Usage: bash results/locomotion/curve/run_curve.sh 40000 60000 ...   (one core: OMP_NUM_THREADS=1 taskset -c 0 ...)
set -euo pipefail
RUN=runs/hopper-medium-v2-quick-diffuser-long
VALUE=src/rediffuser/assets/checkpoints/hopper-medium-quick-value
OUT=results/locomotion/curve
if [ ! -d "$RUN" ]; then cp -r runs/hopper-medium-v2-quick-diffuser "$RUN"; fi
for steps in "$@"; do
    rediffuser train diffuser --dataset hopper-medium-v2 --preset quick --steps "$steps" --out "$RUN" --no-progress
    rediffuser export --checkpoint "$RUN" --out "runs/hopper-curve/step$steps"
    E="rediffuser eval --checkpoint runs/hopper-curve/step$steps --value $VALUE --planner diffuser --env hopper-medium-v2
       --seeds 0 --episodes 10 --sampler dpm++2m --sampling-steps 5 --candidates 64 --no-progress --no-plot"
    $E --out "$OUT/diffuser-quick-step$steps-dpm5-guided.json"
    $E --guide-scale 0 --out "$OUT/diffuser-quick-step$steps-dpm5-scale0.json"
done
cp "$RUN/metrics.jsonl" "$OUT/train-metrics.jsonl"
