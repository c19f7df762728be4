"""Pair the probe's points with the nine-dataset experiment's Diffuser episodes (same reset states); summarise.

``--tag value-plus20k`` (the default): the 30k-step value models of ``run_point.sh``; ``--tag first-candidate``: the
one unranked candidate of ``run_first_candidate.sh``; ``--tag value-cleanNk``: the values of ``run_clean.sh``
trained mostly at step 0; ``--tag value-seedS``: the quick value retrained with training seed S
(``run_value_seed.sh``); ``--tag candidates256``: ``run_candidates.sh``.

    python results/locomotion/probes/value-steps/paired.py walker2d-medium-replay-v2 walker2d-medium-expert-v2

For every dataset and every seed with a point (``DATASET-TAG-seedS.json``), the per-episode normalized
scores beside the experiment's (``../../experiment-quick/DATASET/seedS.json``, variant ``diffuser``: the 10k-step
value); prints a table and writes ``summary-TAG.json`` here: per seed the two means, and over all episodes the mean
paired difference with its standard error and the count of better episodes. ``--against TAG`` pairs with another
tag's points instead (``value-10k``: the experiment's own value through the probe's path on the probe's machine,
the control; writes ``summary-TAG-against-OTHER.json``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from rediffuser._io import write_json_atomic

HERE = Path(__file__).parent
EXPERIMENT = HERE.parent.parent / "experiment-quick"


def baseline_scores(dataset: str, seed: int, against: str | None, points: Path = HERE) -> list[float] | None:
    """The experiment's Diffuser episodes of ``seed``, or those of the probe point ``against`` (None if missing)."""
    if against is None:
        path = EXPERIMENT / dataset / f"seed{seed}.json"
        if not path.exists():  # a held-out seed the experiment did not run
            return None
        return json.loads(path.read_text())["variants"]["diffuser"]["normalized_scores"]
    path = points / f"{dataset}-{against}-seed{seed}.json"
    return json.loads(path.read_text())["per_seed"][0]["normalized_scores"] if path.exists() else None


def paired(dataset: str, tag: str, against: str | None = None, points: Path = HERE, min_seed: int = 0) -> dict:
    seeds, new_all, old_all = [], [], []
    for point in sorted(points.glob(f"{dataset}-{tag}-seed*.json")):
        seed = int(point.stem.rsplit("seed", 1)[1])
        if seed < min_seed:
            continue
        new = json.loads(point.read_text())["per_seed"][0]["normalized_scores"]
        old = baseline_scores(dataset, seed, against, points)
        if old is None:
            continue  # the baseline point of this seed is not there (yet)
        if len(new) != len(old):
            raise SystemExit(f"{point}: {len(new)} episodes against the experiment's {len(old)}")
        seeds.append({"seed": seed, "point": float(np.mean(new)), "experiment": float(np.mean(old))})
        new_all += new
        old_all += old
    if not seeds:
        raise SystemExit(f"no points for {dataset} ({tag}) in {points}")
    difference = np.asarray(new_all) - np.asarray(old_all)
    return {
        "dataset": dataset,
        "seeds": seeds,
        "episodes": len(difference),
        "point_mean": float(np.mean(new_all)),
        "experiment_mean": float(np.mean(old_all)),
        "paired_difference": float(difference.mean()),
        "paired_standard_error": float(difference.std(ddof=1) / np.sqrt(len(difference))),
        "better_episodes": int((difference > 0).sum()),
        "spread_of_seed_means": {
            "point": float(np.std([s["point"] for s in seeds], ddof=1)) if len(seeds) > 1 else None,
            "experiment": float(np.std([s["experiment"] for s in seeds], ddof=1)) if len(seeds) > 1 else None,
        },
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("datasets", nargs="+")
    parser.add_argument("--tag", default="value-plus20k")
    parser.add_argument(
        "--against",
        default=None,
        help="pair with this probe tag's points (same machine and path, e.g. value-10k) instead of the experiment",
    )
    parser.add_argument(
        "--points", type=Path, default=HERE, help="the folder of the points (and of the summary written); default: here"
    )
    args = parser.parse_args()
    rows = [paired(dataset, args.tag, args.against, args.points) for dataset in args.datasets]
    baseline = args.against or "experiment"
    print(f"| dataset | seeds: {args.tag} / {baseline} | {args.tag} | {baseline} | paired | better |")
    print("|---|---|---|---|---|---|")
    for row in rows:
        per_seed = ", ".join(f"{s['point']:.1f} / {s['experiment']:.1f}" for s in row["seeds"])
        print(
            f"| {row['dataset']} | {per_seed} | {row['point_mean']:.1f} | {row['experiment_mean']:.1f} | "
            f"{row['paired_difference']:+.1f} ± {row['paired_standard_error']:.1f} | "
            f"{row['better_episodes']} of {row['episodes']} |"
        )
    name = f"summary-{args.tag}" + (f"-against-{args.against}" if args.against else "")
    write_json_atomic(args.points / f"{name}.json", {"tag": args.tag, "against": baseline, "rows": rows})


if __name__ == "__main__":
    main()
