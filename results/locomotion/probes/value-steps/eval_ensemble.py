"""Rank the candidates by the mean of several value models (a probe, not a planner option yet).

The value-model seed probe (``run_value_seed.sh``) shows that two quick values trained alike, differing only in
their training seed, plan 10-15 points apart on walker2d-medium-expert: the ranking follows one model's errors on
the generated candidates. Averaging independent models' ``J(x, 0)`` is the usual cure for that. This runs exactly
the evaluation of ``eval_value.sh`` (``rediffuser eval --planner diffuser`` with 64 unguided candidates,
DPM-Solver++(2M) 5, Winograd, 10 episodes of one seed, the experiment's reset states) with the guide's value
replaced by the mean of the given value models (all checked against the Diffuser like ``--value``):

    OMP_NUM_THREADS=1 taskset -c 0 python results/locomotion/probes/value-steps/eval_ensemble.py \
        walker2d-medium-expert-v2 value-ensemble2 0 runs/walker2d-medium-expert-v2-quick-value \
        runs/walker2d-medium-expert-v2-quick-value-seed1

writes ``DATASET-TAG-seedSEED.json`` here (``paired.py --tag TAG`` pairs it with the experiment).
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import torch
from torch import nn

from rediffuser._io import write_json_atomic
from rediffuser.evaluation.harness import evaluate
from rediffuser.evaluation.loading import build_planner, value_guide
from rediffuser.hardware import machine
from rediffuser.planning.options import GuideOptions, PlannerOptions
from rediffuser.training.runs import load_diffusion_model

HERE = Path(__file__).parent


class MeanValue(nn.Module):
    """``J(x, t)`` as the mean of several value models' outputs."""

    def __init__(self, values: list[nn.Module]) -> None:
        super().__init__()
        self.values = nn.ModuleList(values)

    def forward(self, x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        return torch.stack([value(x, t) for value in self.values]).mean(dim=0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("dataset")
    parser.add_argument("tag")
    parser.add_argument("seed", type=int)
    parser.add_argument("values", nargs="+", type=Path)
    parser.add_argument("--diffuser", default=None, help="default: runs/DATASET-quick-diffuser")
    args = parser.parse_args()
    torch.set_num_threads(1)
    device = torch.device("cpu")
    diffuser = args.diffuser or f"runs/{args.dataset}-quick-diffuser"
    options = PlannerOptions(
        sampler="dpm++2m", steps=5, candidates=64, value=args.values[0], guide=GuideOptions(scale=0.0),
        conv="winograd",
    )  # fmt: skip
    planner = build_planner("diffuser", diffuser, args.dataset, device, options)
    _, meta = load_diffusion_model(diffuser, device)
    guides = [value_guide(path, meta, options, device) for path in args.values]
    planner.guide = dataclasses.replace(planner.guide, value=MeanValue([guide.value for guide in guides]))
    result = evaluate(planner, args.dataset, 10, [args.seed], progress=False)
    result["checkpoint"] = diffuser
    result["values"] = [str(path) for path in args.values]
    result["machine"] = machine()
    out = HERE / f"{args.dataset}-{args.tag}-seed{args.seed}.json"
    write_json_atomic(out, result)
    print(f"{args.dataset} seed {args.seed}: {result['overall']['mean']:.1f}; wrote {out}")


if __name__ == "__main__":
    main()
