import numpy as np
import torch

from rediffuser.envs.kuka import FLAG_INDICES, KukaEpisodes, block_columns
from rediffuser.evaluation.loading import build_planner
from rediffuser.planning.options import PlannerOptions

p = build_planner(
    "diffuser",
    "runs/kuka-stacking-4000-quick-diffuser",
    "kuka-stacking-v0",
    torch.device("cpu"),
    PlannerOptions(sampler="ddim", steps=10),
)
b = KukaEpisodes("kuka", 4, seed=0)
plans = p.plan(b.observations, None, torch.Generator().manual_seed(0))
for plan in plans:
    s = plan.observations
    flags = s[:, list(FLAG_INDICES)]
    print("joint range", np.round(s[:, :7].min(0), 2), np.round(s[:, :7].max(0), 2))
    print("flags max per block", np.round(flags.max(0), 2), "steps>0.5", (flags > 0.5).sum(0))
    print("block z max", [round(float(s[:, block_columns(i)[0]][:, 2].max()), 3) for i in range(4)])
