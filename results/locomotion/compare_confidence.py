"""Compare two confidence presets of the locomotion experiment on the datasets both folders have finished.

    python results/locomotion/compare_confidence.py   # experiment-quick against experiment-quick-reference

Each folder pairs its own Diffuser and ReDiffuser episodes (same seeds, reset states and generator): the paired
gain is ReDiffuser minus Diffuser per episode within a folder (mean ± standard error over its episodes). The two
folders' Diffuser halves are the same planner on the same models, so their scores agree episode for episode except
for seeds planned compiled in one folder (float rounding, then chaotic dynamics). Writes ``confidence-presets.json``
beside this script and prints a Markdown table.
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

from rediffuser.experiments.locomotion import DATASETS

HERE = Path(__file__).resolve().parent


def seed_scores(folder: Path, dataset: str) -> dict[int, dict[str, list[float]]]:
    """Per finished seed, both planners' normalized episode scores."""
    seeds = {}
    for path in sorted((folder / dataset).glob("seed*.json")):
        if path.name.endswith(".part.json"):
            continue
        result = json.loads(path.read_text())
        seeds[result["seed"]] = {k: v["normalized_scores"] for k, v in result["variants"].items()}
    return seeds


def stats(values: list[float]) -> dict[str, float]:
    sem = statistics.stdev(values) / len(values) ** 0.5 if len(values) > 1 else float("nan")
    return {"mean": statistics.fmean(values), "sem": sem}


def folder_row(seeds: dict[int, dict[str, list[float]]]) -> dict[str, object]:
    """Means, spread of the seed means and the paired per-episode gain of one folder's seeds."""
    row: dict[str, object] = {"seeds": sorted(seeds)}
    for planner in ("diffuser", "rediffuser"):
        means = [statistics.fmean(s[planner]) for s in seeds.values()]
        row[planner] = {
            "mean": statistics.fmean(means),
            "std_across_seeds": statistics.stdev(means) if len(means) > 1 else 0.0,
            "per_seed_means": means,
        }
    gains = [r - d for s in seeds.values() for d, r in zip(s["diffuser"], s["rediffuser"], strict=True)]
    row["paired_gain"] = stats(gains)
    return row


def compare(a: Path, b: Path) -> dict[str, dict[str, object]]:
    """Rows for the datasets whose seeds are finished in both folders (the same seeds)."""
    rows = {}
    for dataset in DATASETS:
        first, second = seed_scores(a, dataset), seed_scores(b, dataset)
        common = sorted(set(first) & set(second))
        if not common:
            continue
        rows[dataset] = {
            a.name: folder_row({s: first[s] for s in common}),
            b.name: folder_row({s: second[s] for s in common}),
        }
    return rows


def markdown(rows: dict[str, dict[str, object]], a: str, b: str) -> str:
    def cell(entry: dict[str, float]) -> str:
        return f"{entry['mean']:.1f} ± {entry['std_across_seeds']:.1f}"

    lines = [
        f"| dataset | seeds | Diffuser ({b}) | ReDiffuser ({a}) | paired gain | ReDiffuser ({b}) | paired gain |",
        "|---|---|---|---|---|---|---|",
    ]
    for dataset, row in rows.items():
        first, second = row[a], row[b]
        lines.append(
            f"| {dataset} | {len(first['seeds'])} | {cell(second['diffuser'])} | {cell(first['rediffuser'])} | "
            f"{gain(first)} | {cell(second['rediffuser'])} | {gain(second)} |"
        )
    if rows:
        average = {
            name: statistics.fmean(row[folder][planner]["mean"] for row in rows.values())
            for name, folder, planner in (("d", b, "diffuser"), ("ra", a, "rediffuser"), ("rb", b, "rediffuser"))
        }
        wins = {folder: sum(row[folder]["paired_gain"]["mean"] >= 0 for row in rows.values()) for folder in (a, b)}
        lines.append(
            f"| **average of {len(rows)}** (ReDiffuser >= Diffuser, paired: {wins[a]} / {wins[b]}) | - | "
            f"{average['d']:.1f} | {average['ra']:.1f} | - | {average['rb']:.1f} | - |"
        )
    return "\n".join(lines)


def gain(row: dict[str, object]) -> str:
    return f"{row['paired_gain']['mean']:+.1f} ± {row['paired_gain']['sem']:.1f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--first", type=Path, default=HERE / "experiment-quick")
    parser.add_argument("--second", type=Path, default=HERE / "experiment-quick-reference")
    parser.add_argument("--out", type=Path, default=HERE / "confidence-presets.json")
    args = parser.parse_args()
    rows = compare(args.first, args.second)
    args.out.write_text(json.dumps({"first": args.first.name, "second": args.second.name, "rows": rows}, indent=1))
    print(markdown(rows, args.first.name, args.second.name))


if __name__ == "__main__":
    main()
