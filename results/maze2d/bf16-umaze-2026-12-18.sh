#!/usr/bin/env bash
# Quality of bf16 planning (issue 11) on a CPU with AMX: the committed umaze evaluations re-run with --precision
# bf16 (autocast; fp32 weights), same shipped checkpoints, seeds and episodes (per-episode random streams), so
# every episode is paired with the fp32 file of the same name without "-bf16"; then the paired comparison.
# Only meaningful where the CPU computes bf16 natively (lscpu: amx_bf16 / avx512_bf16); elsewhere it is slow.
set -e
S=src/rediffuser/assets/checkpoints
R=results/maze2d
E="rediffuser eval --checkpoint $S/maze2d-umaze-quick-diffuser --env maze2d-umaze-v1 --episodes 100 --seeds 0 1 2 --no-progress --precision bf16"
$E --out $R/diffuser-quick-umaze-single-bf16.json
$E --sampler dpm++2m --sampling-steps 4 --out $R/diffuser-quick-umaze-single-dpm4-bf16.json
$E --planner rediffuser --confidence $S/maze2d-umaze-quick-confidence --sampler dpm++2m --sampling-steps 4 \
   --out $R/rediffuser-quick-umaze-single-dpm4-bf16.json
python benchmarks/paired_quality.py --out benchmarks/results/bf16_quality_umaze.json \
    $R/diffuser-quick-umaze-single.json=$R/diffuser-quick-umaze-single-bf16.json \
    $R/diffuser-quick-umaze-single-dpm4.json=$R/diffuser-quick-umaze-single-dpm4-bf16.json \
    $R/rediffuser-quick-umaze-single-dpm4.json=$R/rediffuser-quick-umaze-single-dpm4-bf16.json
