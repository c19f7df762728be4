"""Which episodes fall, point by point: is a fall a property of the reset state or luck along the episode?

Every probe point and the experiment's two planners ran the same 30 reset states (3 seeds x 10 episodes) of a
dataset; this prints one row per point with three seeds (x: the episode ended before step 950) and, below, how many
points fell in each episode:

    python results/locomotion/probes/fall_pattern.py walker2d-medium-expert-v2
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

HERE = Path(__file__).parent
EXPERIMENT = HERE.parent / "experiment-quick"


def lengths_by_point(dataset: str) -> dict[str, dict[int, list[int]]]:
    points: dict[str, dict[int, list[int]]] = {}
    for path in HERE.glob(f"*/{dataset}-*-seed[0-9].json"):
        result = json.loads(path.read_text())
        if "per_seed" not in result:
            continue
        tag = path.stem[len(dataset) + 1 :].rsplit("-seed", 1)[0]
        points.setdefault(f"{path.parent.name}/{tag}", {})[int(path.stem[-1])] = result["per_seed"][0]["lengths"]
    for seed_file in EXPERIMENT.glob(f"{dataset}/seed[0-9].json"):
        for variant, result in json.loads(seed_file.read_text())["variants"].items():
            points.setdefault(f"experiment/{variant}", {})[int(seed_file.stem[-1])] = result["lengths"]
    return points


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("dataset")
    parser.add_argument("--full", type=int, default=950, help="an episode shorter than this fell")
    args = parser.parse_args()
    points = {tag: seeds for tag, seeds in lengths_by_point(args.dataset).items() if set(seeds) >= {0, 1, 2}}
    falls = np.array([[n < args.full for s in (0, 1, 2) for n in points[tag][s]] for tag in sorted(points)])
    width = max(len(tag) for tag in points)
    for tag, row in zip(sorted(points), falls, strict=True):
        print(f"{tag:{width}s} {''.join('x' if fell else '.' for fell in row)} {row.sum():2d}")
    print(f"{'points that fell':{width}s} {''.join(str(min(9, int(n))) for n in falls.sum(axis=0))} (of {len(points)})")


if __name__ == "__main__":
    main()
