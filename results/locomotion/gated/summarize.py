"""Score against compute per step for confidence-gated execution on hopper-medium-v2: ``gated.json``, ``gated.md``
and ``gated.png`` beside this file.

Reads ``seed*-*.json`` written by ``run_gated.sh`` (one file per seed and execution setting) and, as the K = 1
reference (replanning at every step, the paper's protocol), ReDiffuser's per-seed results in
``../experiment-quick-20k/hopper-medium-v2/`` (same shipped models, planner settings and reset states; noise drawn by
the harness of that time, so the reference is not paired episode by episode).

    python results/locomotion/gated/summarize.py                      # this folder (the former shipped models)
    python results/locomotion/gated/summarize.py results/locomotion/gated-40k results/locomotion/experiment-quick-40k
"""

from __future__ import annotations

import json
import re
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
EXPERIMENT = HERE.parent / "experiment-quick-20k" / "hopper-medium-v2"
if len(sys.argv) == 3:  # another folder of gated runs and the experiment that gives its K = 1 row
    HERE, EXPERIMENT = Path(sys.argv[1]).resolve(), Path(sys.argv[2]).resolve() / "hopper-medium-v2"
NAME = re.compile(r"seed(\d+)-(k\d+(?:-gate-\d+)?)\.json$")


def setting_of(label: str) -> dict:
    """``k8-gate-2260`` -> actions 8, threshold -2260; ``k4`` -> actions 4, no gate."""
    parts = label.split("-")
    return {"actions": int(parts[0][1:]), "min_confidence": -float(parts[2]) if len(parts) == 3 else None}


def episodes_of(result: dict) -> dict:
    """Per-episode scores, falls and lengths, and the seed's decisions and steps, of one eval result."""
    seed = result["per_seed"][0]
    return {
        "scores": seed["normalized_scores"],
        "fell": [bool(f) for f in seed["fell"]],
        "lengths": seed["lengths"],
        "decisions": seed["timing"]["decisions"],
        "steps": seed["timing"].get("steps", int(np.sum(seed["lengths"]))),
        "plan_seconds": seed["timing"]["plan_seconds"] + seed["timing"].get("gate_seconds", 0.0),
        "scoring_share": seed["timing"].get("scoring_share"),
    }


def reference_runs() -> dict[int, dict]:
    """K = 1: ReDiffuser in the locomotion experiment, per seed."""
    runs = {}
    for path in sorted(EXPERIMENT.glob("seed*.json")):
        payload = json.loads(path.read_text())
        variant = payload["variants"]["rediffuser"]
        runs[int(payload["seed"])] = {
            "scores": variant["normalized_scores"],
            "fell": [bool(f) for f in variant["fell"]],
            "lengths": variant["lengths"],
            "decisions": int(np.sum(variant["lengths"])),  # one decision per step per episode
            "steps": int(np.sum(variant["lengths"])),
            "plan_seconds": None,
            "scoring_share": None,
        }
    return runs


def row(label: str, runs: dict[int, dict], source: str) -> dict:
    seeds = sorted(runs)
    seed_means = [float(np.mean(runs[s]["scores"])) for s in seeds]
    scores = np.concatenate([runs[s]["scores"] for s in seeds])
    steps = sum(runs[s]["steps"] for s in seeds)
    timed = [runs[s]["plan_seconds"] for s in seeds if runs[s]["plan_seconds"] is not None]
    shares = [runs[s]["scoring_share"] for s in seeds if runs[s]["scoring_share"] is not None]
    return {
        "setting": label,
        **setting_of(label),
        "source": source,
        "seeds": seeds,
        "episodes": int(scores.size),
        "score": float(scores.mean()),
        "sem": float(scores.std(ddof=1) / np.sqrt(scores.size)) if scores.size > 1 else 0.0,
        "seed_means": seed_means,
        "std_across_seeds": float(np.std(seed_means, ddof=1)) if len(seed_means) > 1 else 0.0,
        "fell": int(sum(np.sum(runs[s]["fell"]) for s in seeds)),
        "mean_length": float(np.mean(np.concatenate([runs[s]["lengths"] for s in seeds]))),
        "decisions_per_step": sum(runs[s]["decisions"] for s in seeds) / max(steps, 1),
        "ms_per_step": 1000 * sum(timed) / steps if len(timed) == len(seeds) else None,
        "scoring_share": float(np.mean(shares)) if shares else None,
    }


def collect() -> list[dict]:
    by_label: dict[str, dict[int, dict]] = defaultdict(dict)
    for path in sorted(HERE.glob("seed*-*.json")):
        match = NAME.search(path.name)
        if match:
            by_label[match.group(2)][int(match.group(1))] = episodes_of(json.loads(path.read_text()))
    rows = [row("k1", reference_runs(), f"{EXPERIMENT.parent.name} (ReDiffuser)")] if EXPERIMENT.exists() else []
    rows += [row(label, runs, "run_gated.sh") for label, runs in by_label.items()]
    return sorted(rows, key=lambda r: (r["actions"], r["min_confidence"] is not None, -(r["min_confidence"] or 0)))


def markdown(rows: list[dict]) -> str:
    lines = [
        "| execution | seeds x episodes | normalized score | spread of seed means | fell | mean length | "
        "decisions per step | ms per step (one core) | scoring share of a decision |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        gate = "" if r["min_confidence"] is None else f", gate c >= {r['min_confidence']:g}"
        label = "replan every step (K 1)" if r["actions"] == 1 else f"K {r['actions']}{gate}"
        ms = "-" if r["ms_per_step"] is None else f"{r['ms_per_step']:.0f}"
        share = "-" if r["scoring_share"] is None else f"{100 * r['scoring_share']:.1f}%"
        lines.append(
            f"| {label} | {len(r['seeds'])} x {r['episodes'] // max(len(r['seeds']), 1)} | {r['score']:.1f} ± "
            f"{r['sem']:.1f} | {r['std_across_seeds']:.1f} | {r['fell']} / {r['episodes']} | {r['mean_length']:.0f} | "
            f"{r['decisions_per_step']:.2f} | {ms} | {share} |"
        )
    return "\n".join(lines) + "\n"


def plot(rows: list[dict], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for gated, marker, name in ((False, "o", "open loop (K actions, no gate)"), (True, "s", "confidence-gated")):
        points = [r for r in rows if (r["min_confidence"] is not None) == gated]
        ax.errorbar([r["decisions_per_step"] for r in points], [r["score"] for r in points],
                    yerr=[r["sem"] for r in points], fmt=marker, capsize=3, label=name)  # fmt: skip
        for r in points:
            ax.annotate(r["setting"], (r["decisions_per_step"], r["score"]), fontsize=7, xytext=(4, 4),
                        textcoords="offset points")  # fmt: skip
    ax.set_xscale("log")
    ax.set_xlabel("decisions per environment step (planner compute)")
    ax.set_ylabel("normalized score")
    ax.set_title("hopper-medium-v2, quick ReDiffuser: score against compute")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=120)


def main() -> None:
    rows = collect()
    (HERE / "gated.json").write_text(json.dumps({"rows": rows}, indent=2) + "\n")
    (HERE / "gated.md").write_text(markdown(rows))
    plot(rows, HERE / "gated.png")
    print(markdown(rows))


if __name__ == "__main__":
    main()
