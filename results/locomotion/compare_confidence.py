"""Compare two confidence presets of the locomotion experiment, seed by seed, on the seeds both folders have.

    python results/locomotion/compare_confidence.py   # experiment-quick-quick against experiment-quick

(the paper's squared distance, ``--confidence-preset quick``, against the quick preset's own, the reference code's
Euclidean norm on raw states; before the twentieth session these folders were experiment-quick and
experiment-quick-reference).

Each folder pairs its own Diffuser and ReDiffuser episodes (same seeds, reset states and generator): the paired
gain is ReDiffuser minus Diffuser per episode within a folder (mean ± standard error over its episodes). The two
folders' Diffuser halves are the same planner on the same models, so their scores agree episode for episode except
for seeds planned compiled in one folder (float rounding, then chaotic dynamics). A dataset is complete when both
folders have every seed of their ``experiment.json``; the averages cover the complete datasets only (a partial row
is marked). Writes ``confidence-presets.json`` beside this script and prints a Markdown table.
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

from rediffuser._io import write_json_atomic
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


def planned_seeds(folder: Path) -> set[int]:
    """The seeds that the folder's experiment runs (its ``experiment.json``)."""
    return set(json.loads((folder / "experiment.json").read_text())["config"]["seeds"])


def compare(a: Path, b: Path) -> dict[str, dict[str, object]]:
    """Rows for the datasets with at least one seed finished in both folders (over those seeds); ``complete``:
    every planned seed of both folders is there."""
    planned = planned_seeds(a) | planned_seeds(b)
    rows = {}
    for dataset in DATASETS:
        first, second = seed_scores(a, dataset), seed_scores(b, dataset)
        common = sorted(set(first) & set(second))
        if not common:
            continue
        rows[dataset] = {
            "complete": planned <= set(common),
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
            f"| {dataset}{'' if row['complete'] else ' (partial)'} | {len(first['seeds'])} | "
            f"{cell(second['diffuser'])} | {cell(first['rediffuser'])} | "
            f"{gain(first)} | {cell(second['rediffuser'])} | {gain(second)} |"
        )
    totals = averages(rows, a, b)
    if totals:
        lines.append(
            f"| **average of {totals['datasets']} complete** (ReDiffuser >= Diffuser, paired: {totals['wins'][a]} / "
            f"{totals['wins'][b]}) | - | {totals['diffuser']:.1f} | {totals['rediffuser'][a]:.1f} | - | "
            f"{totals['rediffuser'][b]:.1f} | - |"
        )
        spread = totals["std_across_seeds"]
        lines.append(
            f"| spread across seeds, mean of the complete rows | - | {spread['diffuser']:.1f} | {spread[a]:.1f} | - | "
            f"{spread[b]:.1f} | - |"
        )
    return "\n".join(lines)


def averages(rows: dict[str, dict[str, object]], a: str, b: str) -> dict[str, object] | None:
    """Over the complete rows: mean scores, how many datasets each folder's ReDiffuser is >= its Diffuser on
    (paired gain >= 0), and the mean spread across seeds (the paper's reliability claim); None without any."""
    done = [row for row in rows.values() if row["complete"]]
    if not done:
        return None
    return {
        "datasets": len(done),
        "diffuser": statistics.fmean(row[b]["diffuser"]["mean"] for row in done),
        "rediffuser": {f: statistics.fmean(row[f]["rediffuser"]["mean"] for row in done) for f in (a, b)},
        "wins": {f: sum(row[f]["paired_gain"]["mean"] >= 0 for row in done) for f in (a, b)},
        "std_across_seeds": {
            "diffuser": statistics.fmean(row[b]["diffuser"]["std_across_seeds"] for row in done),
            **{f: statistics.fmean(row[f]["rediffuser"]["std_across_seeds"] for row in done) for f in (a, b)},
        },
    }


def gain(row: dict[str, object]) -> str:
    return f"{row['paired_gain']['mean']:+.1f} ± {row['paired_gain']['sem']:.1f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--first", type=Path, default=HERE / "experiment-quick-quick")
    parser.add_argument("--second", type=Path, default=HERE / "experiment-quick")
    parser.add_argument("--out", type=Path, default=HERE / "confidence-presets.json")
    args = parser.parse_args()
    rows = compare(args.first, args.second)
    a, b = args.first.name, args.second.name
    write_json_atomic(args.out, {"first": a, "second": b, "rows": rows, "averages": averages(rows, a, b)})
    print(markdown(rows, a, b))


if __name__ == "__main__":
    main()
