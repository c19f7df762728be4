#!/usr/bin/env bash
# Score against training steps for the quick hopper-medium Diffuser (issue 13), across sessions. The first run
# warm-starts from the shipped quick Diffuser (20k steps; `--init-from`, fresh optimizer), or from the committed
# results/locomotion/curve/checkpoint-latest$TAG when a later session has lost runs/; each argument is a TOTAL step
# count (the shipped model's 20k included). After each point the planning copy is kept as checkpoint-latest$TAG
# (4 MB, committed) and evaluated on 1 seed x 10 episodes, replanning at every step with DPM-Solver++(2M) 5 steps and
# 64 candidates ranked by the shipped quick value model: EVAL=guided (the dataset's published guide settings),
# scale0 (no guidance, --guide-scale 0), both (default) or none. A guided seed costs up to 40 minutes of one core
# (2.4 s per step for 10 episodes x 64 candidates) when the hopper survives.
# Needs the dataset (rediffuser data generate hopper-medium-v2, ~2 minutes on one core).
# PRECISION=bf16 trains with bf16 autocast (fp32 weights; pays on AMX / AVX-512-BF16 CPUs); evaluation stays fp32.
# BATCH=N trains with N windows per step instead of the preset's 32 (files named -bN: at width 16 and H 32 a step
# of 128 windows costs about 2x one of 32 on one core, so 2x the windows per second).
# FROM=scratch trains a new Diffuser from step 0 instead (a candidate quick preset; files named -scratch-bN, its
# own checkpoint-latest-scratch-bN; a later session without runs/ warm-starts from that copy).
# Usage: BATCH=128 bash results/locomotion/curve/run_curve.sh 30000 40000 ...   (one core: OMP_NUM_THREADS=1 taskset -c 1)
set -euo pipefail
BATCH=${BATCH:-32}
TAG=$([ "$BATCH" = 32 ] && echo "" || echo "-b$BATCH")
if [ "${FROM:-shipped}" = scratch ]; then TAG=-scratch$TAG; START=0; KIND=""; else START=20000; KIND=-warm; fi
RUN=runs/hopper-medium-v2-quick-diffuser$KIND$TAG
VALUE=src/rediffuser/assets/checkpoints/hopper-medium-quick-value
OUT=results/locomotion/curve
LATEST=$OUT/checkpoint-latest$TAG
if [ ! -d "$RUN" ]; then  # a new run: warm from the committed copy if there is one, else from the shipped model
    if [ -f "$LATEST/STEP" ]; then cat "$LATEST/STEP" > "$RUN.base"; else echo "$START" > "$RUN.base"; fi
fi
BASE=$(cat "$RUN.base" 2>/dev/null || echo "$START")
INIT=(--init-from shipped:hopper-medium-quick-diffuser)
if [ "$BASE" -gt "$START" ]; then INIT=(--init-from "$LATEST"); elif [ "$START" = 0 ]; then INIT=(); fi
for total in "$@"; do
    if [ "$total" -le "$BASE" ]; then echo "skip $total (the run starts at $BASE)"; continue; fi
    rediffuser train diffuser --dataset hopper-medium-v2 --preset quick --steps $((total - BASE)) --out "$RUN" \
        --no-progress --precision "${PRECISION:-fp32}" "${INIT[@]}" --set "train.batch_size=$BATCH"
    copy=runs/hopper-curve/step$total$TAG
    rediffuser export --checkpoint "$RUN" --out "$copy"
    rm -rf "$LATEST.new" && cp -r "$copy" "$LATEST.new" && echo "$total" > "$LATEST.new/STEP"
    rm -rf "$LATEST" && mv "$LATEST.new" "$LATEST"
    cp "$RUN/metrics.jsonl" "$OUT/train-metrics$KIND$TAG-from-$BASE.jsonl"
    E="rediffuser eval --checkpoint $copy --value $VALUE --planner diffuser --env hopper-medium-v2
       --seeds 0 --episodes 10 --sampler dpm++2m --sampling-steps 5 --candidates 64 --no-progress --no-plot"
    case "${EVAL:-both}" in
        both|guided) $E --out "$OUT/diffuser-quick-step$total$TAG-dpm5-guided.json" ;;
    esac
    case "${EVAL:-both}" in
        both|scale0) $E --guide-scale 0 --out "$OUT/diffuser-quick-step$total$TAG-dpm5-scale0.json" ;;
    esac
done
