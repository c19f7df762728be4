"""Collect a KUKA Diffuser's score against training steps into ``curve.json`` and ``curve.png``.

Reads ``<tag>-step*-ddim10.json`` in the folder (written by ``run_curve.sh``; for the quick preset's curve here the
12k point is ``../diffuser-quick-step12000-ddim10.json``) and the run's ``metrics.jsonl`` (training loss).

    python results/kuka/curve/summarize.py [--metrics runs/kuka-stacking-4000-quick-diffuser/metrics.jsonl]
    python results/kuka/curve/summarize.py --folder results/kuka/curve-dim64 --tag diffuser-quick-dim64 \
        --model "quick with width 64 (1, 2, 4), x0, L1, T 100, batch 32, 12,000 demonstrations" \
        --metrics runs/kuka-stacking-quick-dim64-diffuser/metrics.jsonl
"""

from __future__ import annotations

import argparse
import json
import os
import re
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent.parent


def points(folder: Path, tag: str) -> list[dict]:
    files = sorted(folder.glob(f"{tag}-step*-ddim10.json"))
    if folder == HERE and tag == "diffuser-quick":  # the quick preset's first point, made by the experiment
        files.append(HERE.parent / "diffuser-quick-step12000-ddim10.json")
    rows = []
    for path in files:
        if not path.exists():
            continue
        result = json.loads(path.read_text())
        step = int(re.search(r"step(\d+)", path.name).group(1))
        per_seed = result["per_seed"]
        rows.append({
            "step": step,
            "score": result["overall"]["mean"],
            "sem": result["overall"]["sem"],
            "std_across_seeds": result["overall"]["std_across_seeds"],
            "full_towers": result["overall"]["success_rate"],
            "episodes_with_a_block_stacked": int(sum(np.count_nonzero(np.asarray(s["normalized_scores"]) > 0)
                                                     for s in per_seed)),
            "episodes": result["overall"]["episodes"],
            "file": os.path.relpath(path.resolve(), ROOT),
        })  # fmt: skip
    return sorted(rows, key=lambda row: row["step"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--metrics", type=Path, default=Path("runs/kuka-stacking-4000-quick-diffuser/metrics.jsonl"))
    parser.add_argument("--folder", type=Path, default=HERE, help="where the evaluations are and the curve goes")
    parser.add_argument("--tag", default="diffuser-quick", help="the evaluations' file-name stem (run_curve.sh's TAG)")
    parser.add_argument("--model", default="quick (width 32, (1, 2, 4), x0, L1, T 100, batch 32)")
    args = parser.parse_args()
    rows = points(args.folder.resolve(), args.tag)
    losses = [json.loads(line) for line in args.metrics.read_text().splitlines()] if args.metrics.exists() else []
    for row in rows:
        near = [m["loss"] for m in losses if row["step"] - 500 < m["step"] <= row["step"]]
        row["train_loss"] = float(np.mean(near)) if near else None
    (args.folder / "curve.json").write_text(json.dumps({"preset": args.model,
                                                 "evaluation": "Diffuser, DDIM 10, 1 sample per plan, 3 seeds x 20",
                                                 "points": rows}, indent=1) + "\n")  # fmt: skip
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, score_axis = plt.subplots(figsize=(6, 3.5))
    steps = [r["step"] for r in rows]
    score_axis.errorbar(steps, [r["score"] for r in rows], yerr=[r["sem"] for r in rows], marker="o", label="score")
    score_axis.set_xlabel("training steps")
    score_axis.set_ylabel("score (partial credit, 3 x 20)")
    if losses:
        loss_axis = score_axis.twinx()
        loss_axis.plot([m["step"] for m in losses], [m["loss"] for m in losses], color="gray", alpha=0.5)
        loss_axis.set_ylabel("training loss (L1 on x0)", color="gray")
    score_axis.set_title(f"KUKA Diffuser, {args.model.split(' (')[0]}: score against steps")
    fig.tight_layout()
    fig.savefig(args.folder / "curve.png", dpi=120)
    for row in rows:
        print(row)


if __name__ == "__main__":
    main()
