#!/usr/bin/env bash
# Is a value trained at the step it ranks at a cheaper lever than a longer one? The planner ranks finished
# candidates by J(x, 0) (guide scale 0), but the quick value spreads its training over all 20 diffusion steps.
# Warm-started from the nine-dataset experiment's 10k-step value, STEPS more steps with FRACTION of the training
# windows at step 0 (`--set diffusion.clean_step_fraction=FRACTION`; the rest uniform, as before), then
# eval_value.sh for seeds 0 1 2 (a seed whose result exists is skipped; the run resumes if interrupted):
#   bash results/locomotion/probes/value-steps/run_clean.sh DATASET STEPS FRACTION CORE
# Writes DATASET-value-cleanSTEPSk-seedSEED.json here (tag value-cleanSTEPSk for paired.py).
set -euo pipefail
cd "$(dirname "$0")/../../../.."
dataset=$1 steps=$2 fraction=$3 core=${4:-0}
here=results/locomotion/probes/value-steps
tag=value-clean$((steps / 1000))k
diffuser=${DIFFUSER:-runs/$dataset-quick-diffuser}
OMP_NUM_THREADS=1 taskset -c "$core" rediffuser train value --dataset "$dataset" --preset quick \
  --init-from "runs/$dataset-quick-value" --steps "$steps" --diffuser "$diffuser" \
  --set "diffusion.clean_step_fraction=$fraction" --out "runs/$dataset-quick-$tag" --no-progress
for seed in 0 1 2; do
  [ -e "$here/$dataset-$tag-seed$seed.json" ] || bash "$here/eval_value.sh" "$dataset" "runs/$dataset-quick-$tag" "$tag" "$seed" "$core"
done
