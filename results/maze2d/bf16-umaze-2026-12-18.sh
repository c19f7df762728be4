#!/usr/bin/env bash
# Quality of bf16 planning (issue 11) on a CPU with AMX: the committed umaze evaluations re-run with --precision
# bf16 (autocast; fp32 weights), same shipped checkpoints, seeds and episodes (per-episode random streams), so
# every episode is paired with the fp32 file of the same name without "-bf16"; then the paired comparison.
# Only meaningful where the CPU computes bf16 natively (lscpu: amx_bf16 / avx512_bf16); elsewhere it is slow.
set -e
R=results/maze2d
bash $R/umaze-variant.sh bf16 --precision bf16
python benchmarks/paired_quality.py --out benchmarks/results/bf16_quality_umaze.json \
    $R/diffuser-quick-umaze-single.json=$R/diffuser-quick-umaze-single-bf16.json \
    $R/diffuser-quick-umaze-single-dpm4.json=$R/diffuser-quick-umaze-single-dpm4-bf16.json \
    $R/rediffuser-quick-umaze-single-dpm4.json=$R/rediffuser-quick-umaze-single-dpm4-bf16.json
