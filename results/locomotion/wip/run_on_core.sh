#!/usr/bin/env bash
# Run the nine-dataset experiment's remaining work for some datasets on one CPU core, one after the other, so that a
# session can keep both cores busy from its first minutes (one call per core, in the background):
#
#   bash results/locomotion/wip/run_on_core.sh 0 hopper-medium-expert-v2 &
#   bash results/locomotion/wip/run_on_core.sh 1 walker2d-medium-expert-v2 &
#
# For each dataset `rediffuser experiment locomotion --preset quick --datasets D`: it generates the dataset's file
# when the cache lacks it (medium-expert: 4-8 minutes), trains or resumes whatever models are missing and runs or
# reuses its three seeds. Pinned to the core with one BLAS thread (as every committed seed ran); the log is
# runs/logs/D.log, each finished dataset a line of runs/logs/run_on_core.log. `SEEDS="1 2" bash ...` runs only
# those seeds (to split a dataset's seeds over the cores once its models exist); `EXTRA="--confidence-preset quick
# --out results/locomotion/experiment-quick-quick" bash ...` passes more options to every call. Run
# `bash results/locomotion/wip/restore.sh` first, and `save.sh` (see this folder's README) before the session ends.
set -euo pipefail
cd "$(dirname "$0")/../../.."
core=$1
shift
rediffuser=${REDIFFUSER:-$PWD/.venv/bin/rediffuser}
mkdir -p runs/logs
export OMP_NUM_THREADS=1
for dataset in "$@"; do
  # shellcheck disable=SC2086  # SEEDS and EXTRA are lists of words
  taskset -c "$core" "$rediffuser" experiment locomotion --preset quick --datasets "$dataset" --no-progress \
    --seeds ${SEEDS:-0 1 2} ${EXTRA:-} >> "runs/logs/$dataset${EXTRA:+-extra}.log" 2>&1
  echo "$dataset: done ($(date -u +%H:%M))" >> runs/logs/run_on_core.log
done
