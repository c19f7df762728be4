"""Pair the expected-action ReDiffuser points with the nine-dataset experiment by reset state; summarise.

    python results/locomotion/probes/expected-action/compare.py

For every dataset with points (``DATASET-expected-seedS.json``, seeds 0-2: the experiment's seeds and reset states)
the per-episode normalized scores beside the experiment's ReDiffuser (the drawn candidate, ``variant rediffuser``)
and Diffuser (``variant diffuser``) episodes of ``../../experiment-quick/DATASET/seedS.json``, and the Diffuser with
the per-dataset elite size chosen on held-out seeds (``../elite-mean/summary-chosen-k.json``). Prints a table and
writes ``summary.json`` here: per dataset the means, the paired differences with their standard errors, and the
spread across seeds (the standard deviation of the seed means, as the experiment's); over the datasets with all
three seeds the average, how many reach the Diffuser, and the mean spreads (issue 14's targets). Held-out seeds
(3 and up, which the experiment never ran) pair ``DATASET-expected-seedS.json`` with ``DATASET-drawn-seedS.json``,
both run here (``expected_action.py DATASET S`` and ``... --drawn``), under ``held_out``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from rediffuser._io import write_json_atomic

HERE = Path(__file__).parent
EXPERIMENT = HERE.parent.parent / "experiment-quick"
ELITE = HERE.parent / "elite-mean"
DATASETS = [
    f"{env}-{level}-v2"
    for level in ("medium", "medium-replay", "medium-expert")
    for env in ("hopper", "walker2d", "halfcheetah")
]


def scores(path: Path, variant: str | None = None) -> list[float]:
    data = json.loads(path.read_text())
    return data["variants"][variant]["normalized_scores"] if variant else data["per_seed"][0]["normalized_scores"]


def chosen_elite(dataset: str, seed: int) -> list[float]:
    """The chosen-K Diffuser's episodes of ``seed``: the elite-8 point, or the experiment's Diffuser where K = 1."""
    rows = json.loads((ELITE / "summary-chosen-k.json").read_text())["rows"]
    k = next(row["chosen_k"] for row in rows if row["dataset"] == dataset)
    if k == 1:
        return scores(EXPERIMENT / dataset / f"seed{seed}.json", "diffuser")
    return scores(ELITE / f"{dataset}-elite-{k}-seed{seed}.json")


def paired(new: list[float], old: list[float]) -> dict[str, float]:
    difference = np.asarray(new) - np.asarray(old)
    return {
        "difference": float(difference.mean()),
        "standard_error": float(difference.std(ddof=1) / np.sqrt(difference.size)),
        "better_episodes": int((difference > 0).sum()),
    }


def dataset_row(dataset: str) -> dict | None:
    seeds = sorted(int(p.stem.rsplit("seed", 1)[1]) for p in HERE.glob(f"{dataset}-expected-seed*.json"))
    seeds = [s for s in seeds if s <= 2]  # the experiment's seeds only
    if not seeds:
        return None
    columns: dict[str, list[list[float]]] = {"expected": [], "rediffuser": [], "diffuser": [], "diffuser_chosen_k": []}
    for seed in seeds:
        experiment = EXPERIMENT / dataset / f"seed{seed}.json"
        columns["expected"].append(scores(HERE / f"{dataset}-expected-seed{seed}.json"))
        columns["rediffuser"].append(scores(experiment, "rediffuser"))
        columns["diffuser"].append(scores(experiment, "diffuser"))
        columns["diffuser_chosen_k"].append(chosen_elite(dataset, seed))
    flat = {name: [x for row in rows for x in row] for name, rows in columns.items()}
    return {
        "dataset": dataset,
        "seeds": seeds,
        "episodes": len(flat["expected"]),
        "mean": {name: float(np.mean(values)) for name, values in flat.items()},
        "std_across_seeds": {
            name: float(np.std([np.mean(r) for r in rows], ddof=1)) if len(rows) > 1 else None
            for name, rows in columns.items()
        },
        "against": {
            name: paired(flat["expected"], flat[name]) for name in ("rediffuser", "diffuser", "diffuser_chosen_k")
        },
    }


def held_out_row(dataset: str) -> dict | None:
    """Expected against drawn on the held-out seeds that have both points."""
    seeds = sorted(
        int(p.stem.rsplit("seed", 1)[1])
        for p in HERE.glob(f"{dataset}-drawn-seed*.json")
        if (HERE / p.name.replace("-drawn-", "-expected-")).exists()
    )
    if not seeds:
        return None
    expected = [x for s in seeds for x in scores(HERE / f"{dataset}-expected-seed{s}.json")]
    drawn = [x for s in seeds for x in scores(HERE / f"{dataset}-drawn-seed{s}.json")]
    means = {"expected": float(np.mean(expected)), "drawn": float(np.mean(drawn))}
    return {"dataset": dataset, "seeds": seeds, "mean": means, "against_drawn": paired(expected, drawn)}


def main() -> None:
    rows = [row for row in map(dataset_row, DATASETS) if row is not None]
    print(
        f"{'dataset':30} {'seeds':>5} {'expected':>8} {'drawn':>8} {'diffuser':>8} {'chosen K':>8}  "
        "vs drawn        vs diffuser"
    )
    for row in rows:
        m, a = row["mean"], row["against"]
        print(
            f"{row['dataset']:30} {len(row['seeds']):>5} {m['expected']:8.1f} {m['rediffuser']:8.1f} "
            f"{m['diffuser']:8.1f} {m['diffuser_chosen_k']:8.1f}  "
            f"{a['rediffuser']['difference']:+6.1f} ± {a['rediffuser']['standard_error']:4.1f}  "
            f"{a['diffuser']['difference']:+6.1f} ± {a['diffuser']['standard_error']:4.1f}"
        )
    complete = [row for row in rows if len(row["seeds"]) == 3]
    totals = {"datasets": len(complete)}
    if complete:
        for name in ("expected", "rediffuser", "diffuser", "diffuser_chosen_k"):
            totals[f"{name}_mean"] = float(np.mean([row["mean"][name] for row in complete]))
            totals[f"{name}_mean_spread"] = float(np.mean([row["std_across_seeds"][name] for row in complete]))
        for name in ("diffuser", "diffuser_chosen_k"):
            totals[f"expected_at_least_{name}"] = sum(row["mean"]["expected"] >= row["mean"][name] for row in complete)
            totals[f"expected_smaller_spread_than_{name}"] = sum(
                row["std_across_seeds"]["expected"] < row["std_across_seeds"][name] for row in complete
            )
        print(json.dumps(totals, indent=1))
    held_out = [row for row in map(held_out_row, DATASETS) if row is not None]
    for row in held_out:
        a = row["against_drawn"]
        print(
            f"held out {row['dataset']} seeds {row['seeds']}: expected {row['mean']['expected']:.1f}, drawn "
            f"{row['mean']['drawn']:.1f}, paired {a['difference']:+.1f} ± {a['standard_error']:.1f}"
        )
    write_json_atomic(HERE / "summary.json", {"rows": rows, "totals": totals, "held_out": held_out})


if __name__ == "__main__":
    main()
