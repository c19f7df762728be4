"""The first plans of a KUKA Diffuser from reset states: joint ranges, the attached flags, how high each block goes.

    python results/kuka/probes/first_plans.py CHECKPOINT [--episodes 4] [--sampler ddim] [--steps 10]

A plan that grips has a flag above 0.5 (the controller's threshold) for the block the arm reaches for, and that
block's planned height rises. Outputs beside this file: ``*-first-plans.txt``.
"""

import numpy as np
from _first_plans import first_plans

from rediffuser.envs.kuka import FLAG_INDICES, block_columns

args, b, plans = first_plans(__doc__.splitlines()[0], episodes=4)
for plan in plans:
    s = plan.observations
    flags = s[:, list(FLAG_INDICES)]
    print("joint range", np.round(s[:, :7].min(0), 2), np.round(s[:, :7].max(0), 2))
    print("flags max per block", np.round(flags.max(0), 2), "steps>0.5", (flags > 0.5).sum(0))
    print("block z max", [round(float(s[:, block_columns(i)[0]][:, 2].max()), 3) for i in range(4)])
