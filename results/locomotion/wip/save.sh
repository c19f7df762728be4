#!/usr/bin/env bash
# The counterpart of restore.sh: copy the nine-dataset experiment's models from runs/ (and each dataset's historical
# decisions from the experiment folder) into this folder, so that the next session can resume them after runs/ is
# lost. A finished run keeps only checkpoint/meta.json, checkpoint/weights.safetensors and metrics.jsonl (the seeds'
# settings name the SHA-256 of those weights); an unfinished one keeps its whole folder, trainer state included, and
# resumes from its last saved step; any file over 20 MB is split into parts (restore.sh joins them). Run it when a
# model finishes and before a session ends, then commit this folder. Every commit of a changed model adds its
# whole size to the session's submission (capped: see DEVELOPMENT.md), so save an unfinished run once, at the end.
# WIP=FOLDER (relative to the repository root) saves the named runs into another folder (e.g. results/kuka/wip for
# the KUKA runs) and leaves the decisions alone.
set -euo pipefail
cd "$(dirname "$0")/../../.."
default=results/locomotion/wip
wip=${WIP:-$default}
if [ "$wip" != "$default" ] && [ "$#" -eq 0 ]; then
  echo "save.sh: with WIP=$wip name the runs to save (save.sh RUN ...): the default is every locomotion run" >&2
  exit 2
fi
mkdir -p "$wip"
finished() {  # whether the run's checkpoint reached its training steps
  python3 -c 'import json, sys; m = json.load(open(sys.argv[1])); sys.exit(m["step"] < m["train_steps"])' "$1"
}
# usage: save.sh [RUN ...]  (the names of runs/ folders to save; default: every runs/*-quick-* folder)
if [ "$#" -gt 0 ]; then runs=("${@/#/runs/}"); else runs=(runs/*-quick-*/); fi
for run in "${runs[@]}"; do
  run=${run%/}
  name=$(basename "$run")
  meta=$run/checkpoint/meta.json
  [ -f "$meta" ] || { echo "skipped $name: no checkpoint yet"; continue; }
  tmp=$(mktemp -d "$wip/.save-XXXXXX")
  chmod 755 "$tmp"
  if finished "$meta"; then
    mkdir -p "$tmp/checkpoint"
    cp "$meta" "$run/checkpoint/weights.safetensors" "$tmp/checkpoint/"
    [ -f "$run/metrics.jsonl" ] && cp "$run/metrics.jsonl" "$tmp/"
    state=finished
  else
    cp -r "$run/." "$tmp/"
    state="unfinished, step $(python3 -c 'import json, sys; print(json.load(open(sys.argv[1]))["step"])' "$meta")"
  fi
  # files over the repo's limit are kept byte for byte in parts of 15 MB (restore.sh joins them): the seeds'
  # settings name the weights' SHA-256
  while IFS= read -r -d '' large; do
    split -b 15000000 -d "$large" "$large.part-"
    rm "$large"
    state="$state, $(basename "$large") in $(ls "$large".part-* | wc -l) parts"
  done < <(find "$tmp" -type f -size +20000000c -print0)
  rm -rf "${wip:?}/$name"
  mv "$tmp" "$wip/$name"
  echo "saved $name ($state)"
done
for file in results/locomotion/experiment-quick/*/decisions.safetensors; do
  [ -e "$file" ] && [ "$wip" = "$default" ] || continue
  dataset=$(basename "$(dirname "$file")")
  cp "$file" "$wip/.$dataset-decisions.tmp"
  mv "$wip/.$dataset-decisions.tmp" "$wip/$dataset-decisions.safetensors"
  echo "saved $dataset's decisions"
done
