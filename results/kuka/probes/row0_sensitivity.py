"""How much a Diffuser's network output moves when its first row moves, at the largest diffusion step.

    python results/kuka/probes/row0_sensitivity.py CHECKPOINT [CHECKPOINT ...]

For 4 inputs of pure noise (as at the first sampling step), adds 1 to every observation number of row 0 and prints
the mean absolute change of the network's output at rows 0, 1, 5, 10, H/2 and H - 1. Any Diffuser checkpoint (the
shipped Maze2D ones too): a model that uses its conditioned first state moves visibly.
"""

import sys

import torch

from rediffuser.evaluation.loading import load_diffusion_model

for checkpoint in sys.argv[1:]:
    diffusion, _ = load_diffusion_model(checkpoint, torch.device("cpu"))
    horizon, top = diffusion.horizon, diffusion.n_timesteps - 1
    x = torch.randn(4, horizon, diffusion.transition_dim, generator=torch.Generator().manual_seed(0))
    steps = torch.full((4,), top, dtype=torch.long)
    moved = x.clone()
    moved[:, 0, diffusion.action_dim :] += 1.0
    with torch.inference_mode():
        # row 0 as the condition too: a model that embeds its conditions sees the move there as well
        outputs = [diffusion.network(y, steps, {0: y[:, 0, diffusion.action_dim :]}) for y in (moved, x)]
        change = (outputs[0] - outputs[1]).abs().mean((0, 2))
    rows = [0, 1, 5, 10, horizon // 2, horizon - 1]
    print(f"{checkpoint} (t {top}): output change at rows {rows}: {[round(float(change[r]), 4) for r in rows]}")
