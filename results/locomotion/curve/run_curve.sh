#!/usr/bin/env bash
# Score against training steps for the quick hopper-medium Diffuser (issue 13). The shipped quick Diffuser
# (20k steps) is the starting point: the first call warm-starts a run from it (`--init-from`, fresh optimizer)
# and later calls extend that run (it resumes); each argument is the run's own step count, so the model has seen
# 20k + N steps. Each checkpoint gets a planning copy and is evaluated on 1 seed x 10 episodes: value-guided (the
# dataset's published guide settings, the shipped quick value model) and value-ranked without guidance
# (--guide-scale 0), DPM-Solver++(2M) 5 steps, 64 candidates, replanning at every step.
# Needs the dataset (rediffuser data generate hopper-medium-v2, ~10 minutes on one core).
# PRECISION=bf16 trains with bf16 autocast (fp32 weights; pays on AMX / AVX-512-BF16 CPUs); evaluation stays fp32.
# BATCH=N trains the continuation with N windows per step instead of the preset's 32 (a separate run and files
# named -bN: at width 16 and H 32 a step of 128 windows costs about 2x one of 32 on one core, so 2x the windows/s).
# Usage: bash results/locomotion/curve/run_curve.sh 20000 40000 ...   (one core: OMP_NUM_THREADS=1 taskset -c 0 ...)
set -euo pipefail
BATCH=${BATCH:-32}
TAG=$([ "$BATCH" = 32 ] && echo "" || echo "-b$BATCH")
RUN=runs/hopper-medium-v2-quick-diffuser-warm$TAG
VALUE=src/rediffuser/assets/checkpoints/hopper-medium-quick-value
OUT=results/locomotion/curve
for steps in "$@"; do
    rediffuser train diffuser --dataset hopper-medium-v2 --preset quick --steps "$steps" --out "$RUN" --no-progress \
        --precision "${PRECISION:-fp32}" --init-from shipped:hopper-medium-quick-diffuser --set "train.batch_size=$BATCH"
    total=$((steps + 20000))
    rediffuser export --checkpoint "$RUN" --out "runs/hopper-curve/step$total$TAG"
    E="rediffuser eval --checkpoint runs/hopper-curve/step$total$TAG --value $VALUE --planner diffuser --env hopper-medium-v2
       --seeds 0 --episodes 10 --sampler dpm++2m --sampling-steps 5 --candidates 64 --no-progress --no-plot"
    $E --out "$OUT/diffuser-quick-step$total$TAG-dpm5-guided.json"
    $E --guide-scale 0 --out "$OUT/diffuser-quick-step$total$TAG-dpm5-scale0.json"
    cp "$RUN/metrics.jsonl" "$OUT/train-metrics-warm$TAG.jsonl"
done
