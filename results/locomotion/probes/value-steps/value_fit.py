"""How well value models rank windows of their own dataset at the diffusion step the planner ranks at (t = 0).

The Diffuser planner keeps the best of 64 candidates from one state by ``J(x, 0)``, so what matters is whether the
value orders *alternatives from nearly the same state* correctly, not its mean squared error over the schedule
(the training loss, dominated by the noisy steps). For ``--queries`` windows drawn from the dataset (seed 0) and
each one's ``--neighbours`` windows whose first states are nearest (normalized, Euclidean) in a pool of
``--pool`` windows, it reports the share of neighbour pairs with different targets that the value orders like the
discounted returns (0.5 = chance), beside the global R^2 and Spearman correlation of ``J(x, 0)`` with the target.
The windows are the training windows (there is no held-out split): this is the fit, not generalisation.

    python results/locomotion/probes/value-steps/value_fit.py walker2d-medium-replay-v2 \
        runs/walker2d-medium-replay-v2-quick-value runs/walker2d-medium-replay-v2-quick-value-plus20k
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from rediffuser._io import write_json_atomic
from rediffuser.cli._common import open_dataset
from rediffuser.config import ValueConfig, from_dict
from rediffuser.hardware import machine
from rediffuser.training.runs import build_windows, load_value_model


def ranks(values: np.ndarray) -> np.ndarray:
    order = np.argsort(values, kind="stable")
    out = np.empty(len(values))
    out[order] = np.arange(len(values))
    return out


def pair_agreement(predicted: np.ndarray, target: np.ndarray, pairs: np.ndarray) -> float:
    """Share of pairs (i, j) with different targets whose predictions are ordered like the targets."""
    left, right = pairs[:, 0], pairs[:, 1]
    differ = target[left] != target[right]
    same_order = np.sign(predicted[left] - predicted[right]) == np.sign(target[left] - target[right])
    return float(same_order[differ].mean())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("dataset")
    parser.add_argument("values", nargs="+", type=Path, help="value runs (the first one's windows are used)")
    parser.add_argument("--pool", type=int, default=50_000)
    parser.add_argument("--queries", type=int, default=2_000)
    parser.add_argument("--neighbours", type=int, default=8)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    torch.set_grad_enabled(False)

    data, name = open_dataset(args.dataset, progress=False)
    models = [load_value_model(path) for path in args.values]
    config = from_dict(ValueConfig, models[0][1]["config"])
    windows = build_windows(data, config, with_values=True)
    rng = np.random.default_rng(0)
    pool = rng.choice(len(windows), size=min(args.pool, len(windows)), replace=False)
    batch = windows.windows(pool)
    target = batch.values[:, 0].numpy().astype(np.float64)
    first_states = batch.conditions[0]

    queries = np.arange(min(args.queries, len(pool)))
    distances = torch.cdist(first_states[queries], first_states)
    distances[torch.arange(len(queries)), torch.from_numpy(queries)] = float("inf")  # not itself
    nearest = distances.topk(args.neighbours, largest=False).indices.numpy()
    pairs = np.stack([np.repeat(queries, args.neighbours), nearest.reshape(-1)], axis=1)
    neighbour_distance = float(distances.gather(1, torch.from_numpy(nearest)).median())

    rows = []
    for path, (value, meta) in zip(args.values, models, strict=True):
        if meta["normalizer"] != models[0][1]["normalizer"]:
            raise SystemExit(f"{path} was trained with another normalizer than {args.values[0]}")
        t0 = torch.zeros(len(pool), dtype=torch.long)
        predicted = (
            torch.cat([value(batch.trajectories[i : i + 4096], t0[i : i + 4096]) for i in range(0, len(pool), 4096)])[
                :, 0
            ]
            .numpy()
            .astype(np.float64)
        )
        residual = predicted - target
        rows.append(
            {
                "value": str(path),
                "total_steps": meta.get("step", 0) + meta.get("initialized_from", {}).get("total_steps", 0),
                "mse_t0": float((residual**2).mean()),
                "r2_t0": float(1 - (residual**2).mean() / target.var()),
                "spearman_t0": float(np.corrcoef(ranks(predicted), ranks(target))[0, 1]),
                "neighbour_pair_agreement_t0": pair_agreement(predicted, target, pairs),
                "global_pair_agreement_t0": pair_agreement(predicted, target, rng.integers(0, len(pool), (20_000, 2))),
            }
        )
        print(
            f"{path}: MSE {rows[-1]['mse_t0']:.0f}  R2 {rows[-1]['r2_t0']:.3f}  Spearman {rows[-1]['spearman_t0']:.3f}"
            f"  pairs of near states {rows[-1]['neighbour_pair_agreement_t0']:.3f}"
            f"  random pairs {rows[-1]['global_pair_agreement_t0']:.3f}"
        )
    out = args.out or Path(__file__).with_name(f"{name}-value-fit.json")
    write_json_atomic(
        out,
        {
            "dataset": name,
            "pool_windows": len(pool),
            "queries": len(queries),
            "neighbours": args.neighbours,
            "median_first_state_distance_of_neighbours": neighbour_distance,
            "target_std": float(target.std()),
            "machine": machine(),
            "values": rows,
        },
    )
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
