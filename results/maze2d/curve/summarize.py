"""Collect a quick Maze2D Diffuser's score against training steps into ``MAZE/curve.json`` and ``MAZE/curve.png``.

Reads ``MAZE/diffuser-quick-step*-ddim16.json`` (written by ``run_curve.sh``: DDIM 16, 1 seed x 100 episodes) and
the training losses of ``MAZE/train-metrics-from-*.jsonl`` (each run of the chain logs its own steps from its base:
``from-N`` is a run warm-started at step N). The earlier 20k-step fp32 run of the quick preset
(``../diffuser-quick-MAZE-single-ddim16.json``, 3 seeds x 100) is drawn beside the curve when it exists.

    python results/maze2d/curve/summarize.py medium
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[2]


def points(maze: str) -> list[dict]:
    """One row per evaluated step of the curve."""
    rows = []
    for path in sorted((HERE / maze).glob("diffuser-quick-step*-ddim16.json")):
        result = json.loads(path.read_text())
        overall = result["overall"]
        rows.append({
            "step": int(re.search(r"step(\d+)", path.name).group(1)),
            "score": overall["mean"],
            "sem": overall["sem"],
            "success_rate": overall["success_rate"],
            "plans_crossing_walls": overall.get("plans_crossing_walls"),
            "episodes": overall["episodes"],
            "file": str(path.relative_to(ROOT)),
        })  # fmt: skip
    return sorted(rows, key=lambda row: row["step"])


def losses(maze: str) -> list[dict]:
    """Logged training losses of every run of the chain, at their total step counts."""
    logged = []
    for path in sorted((HERE / maze).glob("train-metrics-from-*.jsonl")):
        base = int(re.search(r"from-(\d+)", path.name).group(1))
        for line in path.read_text().splitlines():
            if line.strip():
                row = json.loads(line)
                logged.append({"step": base + row["step"], "loss": row["loss"]})
    return sorted(logged, key=lambda row: row["step"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("maze", choices=("umaze", "medium", "large"))
    args = parser.parse_args()
    rows, logged = points(args.maze), losses(args.maze)
    for row in rows:
        near = [m["loss"] for m in logged if row["step"] - 1000 < m["step"] <= row["step"]]
        row["train_loss"] = sum(near) / len(near) if near else None
    earlier = ROOT / "results" / "maze2d" / f"diffuser-quick-{args.maze}-single-ddim16.json"
    reference = json.loads(earlier.read_text())["overall"] if earlier.exists() else None
    payload = {
        "maze": args.maze,
        "preset": "quick (width 16, (1, 4, 8), batch 32, lr 2e-4), trained by run_curve.sh (precision per run: "
        "see each checkpoint's meta)",
        "evaluation": "Diffuser, DDIM 16, 1 seed x 100 episodes, single task",
        "points": rows,
        "earlier_quick_run": None if reference is None else {"file": str(earlier.relative_to(ROOT)), **reference},
    }
    (HERE / args.maze / "curve.json").write_text(json.dumps(payload, indent=1) + "\n")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, score_axis = plt.subplots(figsize=(6.5, 3.6))
    steps = [r["step"] for r in rows]
    score_axis.errorbar(steps, [r["score"] for r in rows], yerr=[r["sem"] for r in rows], marker="o", label="score")
    walls = [100 * (r["plans_crossing_walls"] or 0.0) for r in rows]
    score_axis.plot(steps, walls, marker="x", linestyle="--", label="plans crossing walls (%)")
    if reference is not None:
        score_axis.axhline(reference["mean"], color="C2", linestyle=":", label="earlier 20k-step run (fp32)")
    score_axis.set_xlabel("training steps")
    score_axis.set_ylabel("normalized score / %")
    score_axis.legend(loc="upper left", fontsize=8)
    if logged:
        loss_axis = score_axis.twinx()
        loss_axis.plot([m["step"] for m in logged], [m["loss"] for m in logged], color="gray", alpha=0.4)
        loss_axis.set_ylabel("training loss", color="gray")
    score_axis.set_title(f"Quick Maze2D {args.maze} Diffuser: score against steps")
    fig.tight_layout()
    fig.savefig(HERE / args.maze / "curve.png", dpi=120)
    for row in rows:
        print(row)


if __name__ == "__main__":
    main()
