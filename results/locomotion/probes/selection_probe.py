"""What value-embedded planning changes on a dataset's quick models: at states drawn from the dataset, the top k
candidates by value, their RND distances and the probability softmax(-scaling * d) gives each.

    python results/locomotion/probes/selection_probe.py hopper-medium-v2 [--states 64] [--confidence-preset reference]

Writes results/locomotion/probes/selection-<dataset>-<decision states>-decisions-at-<at>[-<preset>-preset].json
(--confidence-preset: the confidence model's preset, quick by default; --at dataset: states
drawn from the dataset; reset: fresh reset states; --decision-states: where the historical decisions were collected,
with --out the experiment folder that holds them, by default the quick experiment's of those settings, e.g.
experiment-quick-quick for the quick confidence preset). Uses the models of the quick experiment (the Diffuser
and value reused: run the experiment for the dataset first; the decisions and confidence model are made if missing)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from rediffuser._io import write_json_atomic
from rediffuser.confidence import CONFIDENCE_PRESETS
from rediffuser.data.hdf5 import load_d4rl
from rediffuser.data.registry import resolve_dataset
from rediffuser.envs.locomotion import LocomotionEpisodes
from rediffuser.experiments._resume import open_experiment
from rediffuser.experiments.locomotion import (
    IDENTITY,
    _confidence_suffix,
    ensure_models,
    experiment_preset,
    output_suffix,
)
from rediffuser.tasks import task_of_dataset


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("dataset")
    parser.add_argument("--states", type=int, default=64)
    parser.add_argument("--decision-states", choices=("reset", "dataset"), default="reset")
    parser.add_argument("--out", type=Path, help="the experiment folder (default: the quick one of these settings)")
    parser.add_argument("--at", choices=("dataset", "reset"), default="dataset", help="states to plan from")
    parser.add_argument(
        "--confidence-preset", default="quick", choices=CONFIDENCE_PRESETS, help="the confidence model's"
    )
    args = parser.parse_args()
    config = experiment_preset("quick")
    config.decision_states = args.decision_states
    config.confidence_preset = args.confidence_preset
    config.datasets = (args.dataset,)
    out = args.out or Path(f"results/locomotion/experiment-quick{output_suffix('quick', config)}")
    open_experiment(out, "quick", config, IDENTITY)  # the experiment's folder, which it may resume
    models = ensure_models(args.dataset, "quick", config, out, Path("runs"), torch.device("cpu"), progress=False)
    planner = models.rediffuser
    if args.at == "dataset":
        observations = load_d4rl(resolve_dataset(args.dataset)).observations
        states = observations[np.random.default_rng(0).choice(len(observations), args.states, replace=False)]
    else:
        states = LocomotionEpisodes(task_of_dataset(args.dataset).env_ids[0], args.states, seed=99).observations
    proposals = planner.propose(states, None, torch.Generator().manual_seed(0))
    values, distances = proposals.values[0], proposals.distances[:, 0]  # [N, K] at the one horizon
    order = np.argsort(-values, axis=1)[:, : planner.top_k]  # the top k by value, best first
    top_values = np.take_along_axis(values, order, 1)
    top_distances = np.take_along_axis(distances, order, 1)
    logits = -planner.beta * top_distances
    chance = np.exp(logits - logits.max(1, keepdims=True))
    chance /= chance.sum(1, keepdims=True)
    summary = {
        "dataset": args.dataset,
        "states": args.states,
        "at": args.at,
        "decision_states": args.decision_states,
        "top_k": planner.top_k,
        "scaling": planner.beta,
        "confidence_preset": args.confidence_preset,
        "p_best_value_chosen": float(chance[:, 0].mean()),
        # how sharp the selection is: 1 / k = uniform over the top k (plain value ranking among them), 1 = argmin
        "p_largest_mean": float(chance.max(1).mean()),
        "entropy_over_log_k": float(
            (-(chance * np.log(np.clip(chance, 1e-30, None))).sum(1)).mean() / np.log(planner.top_k)
        )
        if planner.top_k > 1
        else 0.0,
        "p_most_familiar_is_best_value": float((top_distances.argmin(1) == 0).mean()),
        "value_gap_best_minus_rest_mean": float((top_values[:, :1] - top_values[:, 1:]).mean()),
        "value_spread_over_candidates_mean": float(values.std(1).mean()),
        "distance_top_k_mean": float(top_distances.mean()),
        "distance_gap_rest_minus_best_mean": float((top_distances[:, 1:] - top_distances[:, :1]).mean()),
        "distance_top_k_median": float(np.median(top_distances)),
        "expected_value_rediffuser_minus_diffuser": float(((chance * top_values).sum(1) - top_values[:, 0]).mean()),
    }
    suffix = _confidence_suffix("quick", config)
    path = Path(
        f"results/locomotion/probes/selection-{args.dataset}-{args.decision_states}-decisions-at-{args.at}{suffix}.json"
    )
    write_json_atomic(path, summary)
    print(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
