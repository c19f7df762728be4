#!/usr/bin/env bash
# Put the nine-dataset experiment's unfinished work back where `rediffuser experiment locomotion --preset quick`
# looks for it (runs/ and the experiment folder are not kept between sessions). Never overwrites what is there.
set -euo pipefail
cd "$(dirname "$0")/../../.."
mkdir -p runs
for run in results/locomotion/wip/*-quick-*/; do
  name=$(basename "$run")
  [ -e "runs/$name" ] || cp -r "$run" "runs/$name"
  parts=(runs/"$name"/checkpoint/weights.safetensors.part-*)
  if [ -e "${parts[0]}" ]; then  # weights that save.sh split (over the repo's 20 MB file limit)
    cat "${parts[@]}" > "runs/$name/checkpoint/.weights.tmp"
    mv "runs/$name/checkpoint/.weights.tmp" "runs/$name/checkpoint/weights.safetensors"
    rm "${parts[@]}"
  fi
done
for file in results/locomotion/wip/*-decisions.safetensors; do
  [ -e "$file" ] || continue
  dataset=$(basename "$file" -decisions.safetensors)
  # the same decisions serve both confidence presets' folders (the reference and the quick distance) and the
  # uniform top-k control's datasets
  for folder in experiment-quick experiment-quick-quick experiment-quick-uniform-top-k; do
    [ "$folder" != experiment-quick-uniform-top-k ] || [ -d "results/locomotion/$folder/$dataset" ] || continue
    target=results/locomotion/$folder/$dataset/decisions.safetensors
    mkdir -p "$(dirname "$target")"
    [ -e "$target" ] || cp "$file" "$target"
  done
done
echo "restored: $(ls runs | tr '\n' ' ')"
