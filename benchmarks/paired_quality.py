"""Quality of a fast path (bf16, Winograd, compilation): episode-by-episode comparison of evaluation results that
ran the same checkpoints on the same seeds and episodes, one file per path.

Each pair is ``BASE=OTHER`` (two ``rediffuser eval`` result files). For every pair it reports both means, the
paired difference with its standard error (:func:`rediffuser.evaluation.results.paired_gain`), how many episodes
scored exactly the same, the largest per-episode difference, and each file's time per decision and CPU (speed is
compared by ``diffuser_speed.py`` in one run, not here), and says whether the difference is within ``--tolerance``
normalized points (the issue's bound: 1 point).

    python benchmarks/paired_quality.py results/maze2d/diffuser-quick-umaze-single.json=\\
        results/maze2d/diffuser-quick-umaze-single-bf16.json --out benchmarks/results/bf16_quality_umaze.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from _common import write_result
from rediffuser.evaluation.results import paired_gain


def episode_scores(result: dict) -> list[list[float]]:
    """Normalized scores grouped by seed, in episode order."""
    return [list(seed["normalized_scores"]) for seed in result["per_seed"]]


def compare(base_path: Path, other_path: Path, tolerance: float) -> dict:
    """The paired comparison of two result files of the same episodes."""
    base, other = (json.loads(Path(p).read_text()) for p in (base_path, other_path))
    if [s["seed"] for s in base["per_seed"]] != [s["seed"] for s in other["per_seed"]]:
        raise SystemExit(f"{base_path} and {other_path} ran different seeds; compare runs of the same episodes")
    base_scores, other_scores = episode_scores(base), episode_scores(other)
    gain = paired_gain(other_scores, base_scores)
    differences = np.concatenate([np.subtract(o, b) for o, b in zip(other_scores, base_scores, strict=True)])
    return {
        "base": str(base_path),
        "other": str(other_path),
        "base_planner": base["planner"],
        "other_planner": other["planner"],
        "base_mean": base["overall"]["mean"],
        "other_mean": other["overall"]["mean"],
        "paired_difference": gain["gain"],
        "paired_difference_sem": gain["gain_sem"],
        "episodes": int(differences.size),
        "episodes_scoring_the_same": int(np.sum(np.abs(differences) < 1e-9)),
        "largest_episode_difference": float(np.max(np.abs(differences))),
        # wall times are each file's own machine's (compare speed with diffuser_speed.py, in one run)
        "base_seconds_per_decision": base["timing"]["seconds_per_decision"],
        "other_seconds_per_decision": other["timing"]["seconds_per_decision"],
        "base_cpu": base.get("machine", {}).get("cpu"),
        "other_cpu": other.get("machine", {}).get("cpu"),
        "tolerance_points": tolerance,
        "within_tolerance": abs(gain["gain"]) <= tolerance,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("pairs", nargs="+", help="BASE=OTHER result files of the same episodes")
    parser.add_argument("--tolerance", type=float, default=1.0, help="normalized points")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    rows = []
    for pair in args.pairs:
        base, sep, other = pair.partition("=")
        if not sep:
            raise SystemExit(f"'{pair}' is not BASE=OTHER; give each pair as two result files joined by '='")
        row = compare(Path(base), Path(other), args.tolerance)
        rows.append(row)
        print(
            f"{Path(other).name}: {row['base_mean']:.1f} -> {row['other_mean']:.1f}, paired "
            f"{row['paired_difference']:+.2f} ± {row['paired_difference_sem']:.2f}, "
            f"{row['episodes_scoring_the_same']} / {row['episodes']} episodes the same, "
            f"within {args.tolerance} point: {row['within_tolerance']}"
        )
    command = "python benchmarks/paired_quality.py " + " ".join(args.pairs) + f" --tolerance {args.tolerance}"
    write_result(args.out, {"command": command + f" --out {args.out}", "comparisons": rows})


if __name__ == "__main__":
    main()
