#!/usr/bin/env bash
# Score against training steps for the quick Maze2D Diffuser of one maze (issue 16), across sessions.
# Each argument is a total step count. The run lives in runs/ (resumable within a session); after each point the
# planning copy is evaluated (DDIM 16, 1 seed x 100 episodes: score and plans crossing walls) and kept as
# results/maze2d/curve/MAZE/checkpoint-latest (a few MB, committed), so that a later session whose runs/ is gone
# warm-starts from it (--init-from; fresh optimizer, recorded in the checkpoint's meta as initialized_from).
# Needs the dataset (rediffuser data generate maze2d-MAZE, about 15 s per 1M transitions).
# PRECISION=bf16 trains with bf16 autocast (fp32 weights; pays on AMX / AVX-512-BF16 CPUs); evaluation stays fp32.
# Usage: bash results/maze2d/curve/run_curve.sh medium 30000 40000 ...   (commit MAZE/ after each point)
set -euo pipefail
MAZE=$1; shift
RUN=runs/maze2d-$MAZE-quick-curve
DIR=results/maze2d/curve/$MAZE
LATEST=$DIR/checkpoint-latest
mkdir -p "$DIR" runs/maze2d-curve
if [ ! -d "$RUN" ]; then  # a new run: from scratch, or warm from the committed copy
    if [ -f "$LATEST/STEP" ]; then cat "$LATEST/STEP" > "$RUN.base"; else echo 0 > "$RUN.base"; fi
fi
BASE=$(cat "$RUN.base")
INIT=()
if [ "$BASE" -gt 0 ]; then INIT=(--init-from "$LATEST"); fi
for total in "$@"; do
    if [ "$total" -le "$BASE" ]; then echo "skip $total (the run starts at $BASE)"; continue; fi
    rediffuser train diffuser --dataset "maze2d-$MAZE-v1" --preset quick --steps $((total - BASE)) --out "$RUN" \
        --precision "${PRECISION:-fp32}" --no-progress "${INIT[@]}"
    copy=runs/maze2d-curve/$MAZE-step$total
    rediffuser export --checkpoint "$RUN" --out "$copy"
    rediffuser eval --checkpoint "$copy" --env "maze2d-$MAZE-v1" --seeds 0 --episodes "${EPISODES:-100}" --sampler ddim \
        --sampling-steps 16 --conv auto --no-progress --out "$DIR/diffuser-quick-step$total-ddim16.json"
    rm -rf "$LATEST.new" && cp -r "$copy" "$LATEST.new" && echo "$total" > "$LATEST.new/STEP"
    rm -rf "$LATEST" && mv "$LATEST.new" "$LATEST"
    cp "$RUN/metrics.jsonl" "$DIR/train-metrics-from-$BASE.jsonl"
    python results/maze2d/curve/summarize.py "$MAZE"  # curve.json and curve.png
done
