#!/usr/bin/env bash
# Put the nine-dataset experiment's unfinished work back where `rediffuser experiment locomotion --preset quick`
# looks for it (runs/ and the experiment folder are not kept between sessions). Never overwrites what is there.
# WIP=FOLDER (relative to the repository root) restores the runs saved there (`WIP=FOLDER save.sh RUN ...`), e.g.
# results/kuka/wip, and no decisions.
set -euo pipefail
cd "$(dirname "$0")/../../.."
default=results/locomotion/wip
wip=${WIP:-$default}
mkdir -p runs
for run in "$wip"/*-quick-*/; do
  [ -d "$run" ] || continue
  name=$(basename "$run")
  [ -e "runs/$name" ] || cp -r "$run" "runs/$name"
  # files that save.sh split (over the repo's 20 MB file limit), joined byte for byte
  while IFS= read -r -d '' first; do
    whole=${first%.part-00}
    cat "$whole".part-* > "$whole.tmp"
    mv "$whole.tmp" "$whole"
    rm "$whole".part-*
  done < <(find "runs/$name" -type f -name '*.part-00' -print0)
done
for file in "$wip"/*-decisions.safetensors; do
  [ -e "$file" ] && [ "$wip" = "$default" ] || continue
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
