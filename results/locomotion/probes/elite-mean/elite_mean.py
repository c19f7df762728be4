"""Execute the mean first action of the best K candidates instead of the best one's (a probe of issue 13).

The value probes (``../value-steps/``, ``../plan-return/``) say that how the 64 candidates are ranked moves the
score by no more than one value model's luck: ranking by explicit predicted returns (learned rewards,
terminations and a terminal value along each plan) plans like ranking by ``J``. The episodes are bimodal: on
walker2d-medium-expert an episode that does not fall scores 95-109 (BC: 80.8), one that falls 9-18. The quick
Diffuser's first action is as noisy as the dataset's own sampled actions (``../first-action.json``), while BC, which
learns the mean action, beats it on five of the nine datasets. Averaging the first actions of the K best candidates
by value (the elite mean of the cross-entropy method and MPPI; Williams et al. 2017, "Information Theoretic MPC")
cuts that noise by up to sqrt(K) and keeps the ranking's preference; K = 1 is the planner as it is, K = 64 the
Diffuser's own mean action at the state.

Everything else is ``../value-steps/eval_value.sh``'s evaluation (the experiment's quick Diffuser and value, 64
unguided candidates, DPM-Solver++(2M) 5, Winograd, the experiment's reset states, 10 episodes of one seed):

    OMP_NUM_THREADS=1 taskset -c 0 python results/locomotion/probes/elite-mean/elite_mean.py \
        walker2d-medium-replay-v2 8 0

writes ``DATASET-elite-K-seedSEED.json`` here, which ``../value-steps/paired.py --tag elite-K --points
results/locomotion/probes/elite-mean DATASETS`` pairs with the experiment by reset state.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from rediffuser._io import write_json_atomic
from rediffuser.assets import shipped_checkpoint
from rediffuser.evaluation.harness import evaluate
from rediffuser.evaluation.loading import build_planner
from rediffuser.hardware import machine
from rediffuser.planning.base import Plan
from rediffuser.planning.diffuser import DiffuserPlanner, elite_mean_action
from rediffuser.planning.options import GuideOptions, PlannerOptions

HERE = Path(__file__).parent
SHIPPED = {"hopper-medium-v2": "hopper-medium-quick"}  # the experiment used the shipped models there


def elite_mean(plan: Plan, top: int) -> Plan:
    """``plan`` with its first action replaced by the mean first action of its ``top`` best candidates by value."""
    if plan.values is None:
        raise SystemExit("the elite mean needs the candidates' values (a value model)")
    actions = plan.actions.copy()
    actions[0] = elite_mean_action(plan.candidates[:, 0, : actions.shape[1]], plan.values, top)
    plan.actions = actions
    plan.info["elite"] = top
    return plan


def with_elite_mean(planner: DiffuserPlanner, top: int) -> DiffuserPlanner:
    plan = planner.plan

    def elite_plan(observations: np.ndarray, goals: np.ndarray | None, generator: torch.Generator) -> list[Plan]:
        return [elite_mean(p, top) for p in plan(observations, goals, generator)]

    planner.plan = elite_plan  # type: ignore[method-assign]
    return planner


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("dataset")
    parser.add_argument("top", type=int, help="K: how many of the best candidates' first actions to average")
    parser.add_argument("seed", type=int)
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.dataset in SHIPPED:
        diffuser = shipped_checkpoint(f"{SHIPPED[args.dataset]}-diffuser")
        value = shipped_checkpoint(f"{SHIPPED[args.dataset]}-value")
    else:
        diffuser, value = f"runs/{args.dataset}-quick-diffuser", f"runs/{args.dataset}-quick-value"
    options = PlannerOptions(
        sampler="dpm++2m", steps=5, candidates=64, value=value, guide=GuideOptions(scale=0.0), conv="winograd"
    )
    planner = build_planner("diffuser", diffuser, args.dataset, torch.device("cpu"), options)
    result = evaluate(with_elite_mean(planner, args.top), args.dataset, 10, [args.seed], progress=False)
    result["checkpoint"], result["value"] = str(diffuser), str(value)
    result["elite"] = {"top": args.top, "rule": "mean first action of the top K candidates by value"}
    result["machine"] = machine()
    out = HERE / f"{args.dataset}-elite-{args.top}-seed{args.seed}.json"
    write_json_atomic(out, result)
    print(f"{args.dataset} K {args.top} seed {args.seed}: {result['overall']['mean']:.1f}; wrote {out}")


if __name__ == "__main__":
    main()
