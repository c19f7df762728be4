"""Choose ``--elite K`` per dataset on held-out evaluation seeds, then score the choice on the experiment's seeds.

The rule, fixed before the held-out seeds of the thirty-first session were all in: for each dataset, K = 8 where
its held-out episodes (evaluation seeds 3 and up, never run by the experiment; K = 8 and K = 1 both run here on one
CPU) score higher on average with K = 8 than with K = 1, paired by reset state; K = 1 otherwise, and where no
held-out pair exists. The chosen K's score on seeds 0-2 is then the experiment's Diffuser (K = 1,
``../../experiment-quick/``) or this folder's elite-K points (the same models and reset states), beside BC.

Second stage (thirty-third session, fixed before its first point): where K = 8 was chosen, K = 64 (the mean first
action of all candidates, which ignores the value) replaces it if its held-out episodes score higher than K = 8's,
paired by reset state on the same held-out seeds.

    python results/locomotion/probes/elite-mean/choose_k.py      # prints the table, writes summary-chosen-k.json
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np

from rediffuser._io import write_json_atomic

HERE = Path(__file__).parent
EXPERIMENT = HERE.parent.parent / "experiment-quick"
DATASETS = tuple(
    f"{env}-{level}-v2"
    for level in ("medium", "medium-replay", "medium-expert")
    for env in ("hopper", "walker2d", "halfcheetah")
)
HELD_OUT_FROM = 3  # evaluation seeds below this one are the experiment's: never used to choose


def _paired():
    spec = importlib.util.spec_from_file_location("paired", HERE.parent / "value-steps" / "paired.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.paired


def test_seed_scores(dataset: str, k: int) -> list[float]:
    """Normalized episode scores on the experiment's seeds 0-2 with ``k``."""
    scores = []
    for seed in (0, 1, 2):
        if k == 1:
            seed_file = json.loads((EXPERIMENT / dataset / f"seed{seed}.json").read_text())
            scores += seed_file["variants"]["diffuser"]["normalized_scores"]
        else:
            point = json.loads((HERE / f"{dataset}-elite-{k}-seed{seed}.json").read_text())
            scores += point["per_seed"][0]["normalized_scores"]
    return scores


def main() -> None:
    paired = _paired()
    summary = json.loads((EXPERIMENT / "summary.json").read_text())["summary"]
    rows = []
    for dataset in DATASETS:
        try:
            held_out = paired(dataset, "elite-8", "elite-1", HERE)
        except SystemExit:  # no held-out pair for this dataset
            held_out = None
        if held_out is not None and min(s["seed"] for s in held_out["seeds"]) < HELD_OUT_FROM:
            raise SystemExit(f"{dataset}: a K = 1 point on an experiment seed; only held-out seeds may choose")
        chosen = 8 if held_out is not None and held_out["paired_difference"] > 0 else 1
        held_out_64 = None
        if chosen == 8:
            held_out_64 = paired(dataset, "elite-64", "elite-8", HERE, min_seed=HELD_OUT_FROM)
            if held_out_64["paired_difference"] > 0:
                chosen = 64
        score = float(np.mean(test_seed_scores(dataset, chosen)))
        bc = summary[dataset]["bc"]["mean"]
        rows.append({
            "dataset": dataset,
            "held_out": held_out,
            "held_out_64_against_8": held_out_64,
            "chosen_k": chosen,
            "test_score": score,
            "k1_test_score": float(np.mean(test_seed_scores(dataset, 1))),
            "bc": bc,
            "above_bc": score > bc,
        })  # fmt: skip
    average = float(np.mean([r["test_score"] for r in rows]))
    above = sum(r["above_bc"] for r in rows)
    print(
        "| dataset | held-out seeds | K 8 / K 1 (held-out) | paired | K 64 / K 8 (held-out) | paired | chosen K | "
        "seeds 0-2, chosen K | K 1 | BC |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        h = r["held_out"]
        seeds = ", ".join(str(s["seed"]) for s in h["seeds"]) if h else "none"
        held = f"{h['point_mean']:.1f} / {h['experiment_mean']:.1f}" if h else "-"
        pair = f"{h['paired_difference']:+.1f} ± {h['paired_standard_error']:.1f}" if h else "-"
        h64 = r["held_out_64_against_8"]
        held64 = f"{h64['point_mean']:.1f} / {h64['experiment_mean']:.1f}" if h64 else "-"
        pair64 = f"{h64['paired_difference']:+.1f} ± {h64['paired_standard_error']:.1f}" if h64 else "-"
        print(
            f"| {r['dataset']} | {seeds} | {held} | {pair} | {held64} | {pair64} | {r['chosen_k']} | "
            f"{r['test_score']:.1f} | "
            f"{r['k1_test_score']:.1f} | {r['bc']:.1f} |"
        )
    k1_average = float(np.mean([r["k1_test_score"] for r in rows]))
    print(f"\naverage of nine: {average:.1f} (K 1 everywhere: {k1_average:.1f}); above BC on {above} of 9")
    write_json_atomic(
        HERE / "summary-chosen-k.json",
        {"rule": __doc__.split("\n\n")[1], "rows": rows, "average": average, "above_bc": above},
    )


if __name__ == "__main__":
    main()
