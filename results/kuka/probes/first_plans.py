"""The first plans of a KUKA Diffuser from reset states: joint ranges, the attached flags, how high each block goes.

    python results/kuka/probes/first_plans.py CHECKPOINT [--episodes 4] [--sampler ddim] [--steps 10]

A plan that grips has a flag above 0.5 (the controller's threshold) for the block the arm reaches for, and that
block's planned height rises. Outputs beside this file: ``*-first-plans.txt``.
"""

import argparse

import numpy as np
import torch

from rediffuser.envs.kuka import FLAG_INDICES, KukaEpisodes, block_columns
from rediffuser.evaluation.loading import build_planner
from rediffuser.planning.options import PlannerOptions

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("checkpoint")
parser.add_argument("--episodes", type=int, default=4)
parser.add_argument("--sampler", default="ddim")
parser.add_argument("--steps", type=int, default=10)
args = parser.parse_args()
options = PlannerOptions(sampler=args.sampler, steps=None if args.sampler == "ddpm" else args.steps)
p = build_planner("diffuser", args.checkpoint, "kuka-stacking-v0", torch.device("cpu"), options)
b = KukaEpisodes("kuka", args.episodes, seed=0)
plans = p.plan(b.observations, None, torch.Generator().manual_seed(0))
for plan in plans:
    s = plan.observations
    flags = s[:, list(FLAG_INDICES)]
    print("joint range", np.round(s[:, :7].min(0), 2), np.round(s[:, :7].max(0), 2))
    print("flags max per block", np.round(flags.max(0), 2), "steps>0.5", (flags > 0.5).sum(0))
    print("block z max", [round(float(s[:, block_columns(i)[0]][:, 2].max()), 3) for i in range(4)])
