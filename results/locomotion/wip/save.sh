#!/usr/bin/env bash
# The counterpart of restore.sh: copy the nine-dataset experiment's models from runs/ (and each dataset's historical
# decisions from the experiment folder) into this folder, so that the next session can resume them after runs/ is
# lost. A finished run keeps only checkpoint/meta.json, checkpoint/weights.safetensors and metrics.jsonl (the seeds'
# settings name the SHA-256 of those weights); an unfinished one keeps its whole folder, trainer state included, and
# resumes from its last saved step; weights over 20 MB are split into parts (restore.sh joins them). Run it when a
# model finishes and before a session ends, then commit this folder. Every commit of a changed model adds its
# whole size to the session's submission (capped: see DEVELOPMENT.md), so save an unfinished run once, at the end.
set -euo pipefail
cd "$(dirname "$0")/../../.."
wip=results/locomotion/wip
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
    if [ "$(stat -c %s "$tmp/checkpoint/weights.safetensors")" -gt 20000000 ]; then  # over the repo's file limit
      # kept byte for byte in parts of 15 MB (restore.sh joins them): the seeds' settings name the file's SHA-256
      split -b 15000000 -d "$tmp/checkpoint/weights.safetensors" "$tmp/checkpoint/weights.safetensors.part-"
      rm "$tmp/checkpoint/weights.safetensors"
      state="finished, weights in $(ls "$tmp"/checkpoint/weights.safetensors.part-* | wc -l) parts"
    fi
  else
    cp -r "$run/." "$tmp/"
    state="unfinished, step $(python3 -c 'import json, sys; print(json.load(open(sys.argv[1]))["step"])' "$meta")"
  fi
  rm -rf "${wip:?}/$name"
  mv "$tmp" "$wip/$name"
  echo "saved $name ($state)"
done
for file in results/locomotion/experiment-quick/*/decisions.safetensors; do
  [ -e "$file" ] || continue
  dataset=$(basename "$(dirname "$file")")
  cp "$file" "$wip/.$dataset-decisions.tmp"
  mv "$wip/.$dataset-decisions.tmp" "$wip/$dataset-decisions.safetensors"
  echo "saved $dataset's decisions"
done
