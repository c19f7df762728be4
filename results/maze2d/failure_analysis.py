"""Why confidence does or does not flag a maze's failures: the Diffuser's executed decisions of an experiment folder,
split by whether the plan crosses a wall, against episode success (issue 16's AUROC target).

    python results/maze2d/failure_analysis.py --folder results/maze2d/experiment-quick-medium --maze medium

Writes ``<folder>/<maze>/failure-analysis.json`` and prints it: per mode, the failure rate with and without a plan
that crosses a wall, and three AUROCs over all seeds' episodes: low confidence as a failure predictor, low
confidence as a wall-crossing predictor, and the wall-crossing flag itself as a failure predictor; and the score of
escalating on the wall check (exact from the paired episodes: ReDiffuser's episode where the Diffuser's plan crosses
a wall, the Diffuser's elsewhere), to set beside the experiment's escalation on confidence (``tables.md``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from rediffuser.evaluation.calibration import auroc


def mode_analysis(seed_files: list[Path]) -> dict:
    """The counts and AUROCs of one mode's Diffuser episodes (positive class: failure, or a plan in a wall)."""
    success, crosses, confidence, diffuser_scores, rediffuser_scores = [], [], [], [], []
    for path in seed_files:
        variants = json.loads(path.read_text())["variants"]
        diffuser = variants["diffuser"]
        success += diffuser["success"]
        crosses += diffuser["plan_crosses_wall"]
        confidence += diffuser["confidences"]
        diffuser_scores += diffuser["normalized_scores"]
        rediffuser_scores += variants["rediffuser"]["normalized_scores"]
    failed = ~np.asarray(success, dtype=bool)
    crossed = np.asarray(crosses, dtype=bool)
    low_confidence = -np.asarray(confidence, dtype=np.float64)  # higher = less familiar
    # the paired episodes: ReDiffuser's episode where the Diffuser's plan crosses a wall, the Diffuser's elsewhere
    escalated = np.where(crossed, rediffuser_scores, diffuser_scores)
    return {
        "seeds": len(seed_files),
        "episodes": len(failed),
        "failures": int(failed.sum()),
        "plans_crossing_walls": int(crossed.sum()),
        "failure_rate_when_crossing": float(failed[crossed].mean()) if crossed.any() else None,
        "failure_rate_otherwise": float(failed[~crossed].mean()) if (~crossed).any() else None,
        "auroc_confidence_for_failure": auroc(low_confidence, failed),
        "auroc_confidence_for_crossing": auroc(low_confidence, crossed),
        "auroc_crossing_for_failure": auroc(crossed.astype(np.float64), failed),
        "diffuser_score": float(np.mean(diffuser_scores)),
        "rediffuser_score": float(np.mean(rediffuser_scores)),
        "escalation_on_the_wall_check": {"score": float(escalated.mean()), "escalated": float(crossed.mean())},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--folder", type=Path, required=True, help="a Maze2D experiment folder")
    parser.add_argument("--maze", required=True, help="umaze, medium or large")
    args = parser.parse_args()
    maze_dir = args.folder / args.maze
    result = {}
    for mode in ("single", "multi"):
        files = sorted((maze_dir / mode).glob("seed*.json"))
        if files:
            result[mode] = mode_analysis(files)
    if not result:
        raise SystemExit(f"no seed files under {maze_dir}/single or /multi; pass an experiment folder and its maze")
    out = maze_dir / "failure-analysis.json"
    tmp = out.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(result, indent=1) + "\n")
    tmp.replace(out)
    print(json.dumps(result, indent=1))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
