"""How close a hopper-medium Diffuser's first planned action is to the behaviour policy, per sampler, no guidance.

For 256 states drawn from the dataset (seed 0), one unguided plan each; the error is the mean absolute difference
between the plan's first action and the behaviour actor's mean action tanh(mu(s)). The floor is the dataset's own
actions (sampled from that actor) against the same mean: a Diffuser that samples the behaviour policy exactly sits
there. Also the plans' jaggedness (mean |second difference| of the planned observations) beside the data's.

    python results/locomotion/probes/first_action.py src/rediffuser/assets/checkpoints/hopper-medium-quick-diffuser \
        results/locomotion/curve/checkpoint-latest-b128 --out results/locomotion/probes/first-action.json
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from rediffuser._io import write_json_atomic
from rediffuser.assets import shipped_actor
from rediffuser.behaviour.actor import load_actor
from rediffuser.data.hdf5 import load_d4rl
from rediffuser.data.registry import resolve_dataset
from rediffuser.evaluation.loading import build_planner
from rediffuser.hardware import machine
from rediffuser.planning.options import PlannerOptions

SAMPLERS = (("ddpm", None), ("dpm++2m", 5), ("ddim", 10))


def jaggedness(observations: np.ndarray, axis: int) -> float:
    return float(np.abs(np.diff(observations, n=2, axis=axis)).mean())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("checkpoints", nargs="+")
    parser.add_argument("--states", type=int, default=256)
    parser.add_argument("--out", type=Path, default=Path("results/locomotion/probes/first-action.json"))
    args = parser.parse_args()
    torch.set_num_threads(1)
    data = load_d4rl(resolve_dataset("hopper-medium-v2", progress=False))
    rows = np.random.default_rng(0).choice(len(data), args.states, replace=False)
    observations = data.observations[rows]
    mean_action = load_actor(shipped_actor("hopper", "medium")).mode(observations)
    floor = float(np.abs(data.actions[rows] - mean_action).mean())
    results = []
    for checkpoint in args.checkpoints:
        for sampler, steps in SAMPLERS:
            options = PlannerOptions(sampler=sampler, steps=steps, candidates=1)
            planner = build_planner("diffuser", checkpoint, "hopper-medium-v2", torch.device("cpu"), options)
            sample = planner.sample(observations, None, torch.Generator().manual_seed(0))
            plans = planner.unnormalize(sample.trajectories)
            action_dim = planner.diffusion.action_dim
            row = {
                "checkpoint": checkpoint,
                "sampler": sampler,
                "steps": steps or planner.diffusion.n_timesteps,
                "first_action_error": float(np.abs(plans[:, 0, :action_dim] - mean_action).mean()),
                "plan_jaggedness": jaggedness(plans[:, :, action_dim:], axis=1),
            }
            results.append(row)
            print(f"{checkpoint} {sampler}-{row['steps']}: first action {row['first_action_error']:.3f} "
                  f"(floor {floor:.3f}), jaggedness {row['plan_jaggedness']:.3f}", flush=True)  # fmt: skip
    payload = {
        "command": "python results/locomotion/probes/first_action.py " + " ".join(args.checkpoints),
        "states": args.states,
        "behaviour_floor": floor,
        "data_jaggedness": jaggedness(data.observations[:10_000], axis=0),
        "results": results,
        "machine": machine(),
    }
    write_json_atomic(args.out, payload)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
