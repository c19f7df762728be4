"""The first rows of a KUKA Diffuser's first plans: does the plan continue from the conditioned state?

    python results/kuka/probes/first_rows.py CHECKPOINT [--episodes 2]

Prints, for the first plans of evaluation seed 0's episodes (DDIM 10), the conditioned state's joints and flags and
then the planned joints, the four attached flags and block 2's position at rows 0, 1, 2, 3, 5, 10, 20 and 40. A
plan that continues from its condition moves the joints by at most about 0.1 rad per row.
"""

import argparse

import numpy as np
import torch

from rediffuser.envs.kuka import FLAG_INDICES, KukaEpisodes, block_columns
from rediffuser.evaluation.loading import build_planner
from rediffuser.planning.options import PlannerOptions

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("checkpoint")
parser.add_argument("--episodes", type=int, default=2)
args = parser.parse_args()
planner = build_planner(
    "diffuser", args.checkpoint, "kuka-stacking-v0", torch.device("cpu"), PlannerOptions(sampler="ddim", steps=10)
)
batch = KukaEpisodes("kuka", args.episodes, seed=0)
observations = batch.observations
plans = planner.plan(observations, None, torch.Generator().manual_seed(0))
np.set_printoptions(precision=2, suppress=True, linewidth=200)
for k, plan in enumerate(plans):
    states = plan.observations
    print(f"episode {k}: condition joints {observations[k][:7]} flags {observations[k][list(FLAG_INDICES)]}")
    for t in (0, 1, 2, 3, 5, 10, 20, 40):
        print(f"  row {t:3d} joints {states[t][:7]} flags {states[t][list(FLAG_INDICES)]} "
              f"block 2 {states[t][block_columns(2)[0]]}")  # fmt: skip
batch.close()
