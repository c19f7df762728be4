"""Does a KUKA Diffuser use its conditioned first state? The x_0 estimate of demonstration windows from home.

    python results/kuka/probes/condition_use.py CHECKPOINT [--dataset PATH] [--windows 64]

Takes the windows that start at row 0 of the first demonstrations (the arm at home, every block where row 0 puts
it), noises them to step t, inpaints row 0 (the condition) and reads the model's estimate of x_0. Prints, per t,
the mean absolute error (normalized units) of the blocks' planned x, y at row 10 against the truth, once with the
window's own row 0 and once with the row 0 of another window. A model that uses its condition gets a small error
with its own row 0 at the largest t, where x_t holds almost nothing of x_0, and a large one with the wrong row 0
(its estimate follows that row); a model that ignores row 0 gets the same error both ways.
"""

import argparse
from pathlib import Path

import numpy as np
import torch

from rediffuser.data.hdf5 import load_d4rl
from rediffuser.data.windows import WindowDataset
from rediffuser.evaluation.loading import load_diffusion_model

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("checkpoint")
parser.add_argument("--dataset", default=str(Path.home() / ".cache/rediffuser/datasets/kuka-stacking-n4000-s0.hdf5"))
parser.add_argument("--windows", type=int, default=64)
args = parser.parse_args()
diffusion, _ = load_diffusion_model(args.checkpoint, torch.device("cpu"))
data = load_d4rl(args.dataset)
windows = WindowDataset(data, diffusion.horizon, "first", "limits", 300, max_start=0)
x0 = windows.windows(np.arange(args.windows)).trajectories
other = x0[:, 0][torch.roll(torch.arange(args.windows), 1)]
block_xy = [c for i in range(4) for c in range(7 + 8 * i, 9 + 8 * i)]
generator = torch.Generator().manual_seed(0)
top = diffusion.n_timesteps - 1
for t in (top, round(0.6 * top), round(0.3 * top)):
    steps = torch.full((args.windows,), t, dtype=torch.long)
    noise = torch.randn(x0.shape, generator=generator)
    x_t = diffusion.sqrt_alphas_cumprod[t] * x0 + diffusion.sqrt_one_minus_alphas_cumprod[t] * noise
    errors = []
    for first in (x0[:, 0], other):
        inpainted = x_t.clone()
        inpainted[:, 0] = first
        with torch.inference_mode():
            estimate = diffusion.denoise(inpainted, steps, {0: first})
        errors.append(float((estimate[:, 10, block_xy] - x0[:, 10, block_xy]).abs().mean()))
    print(f"t {t:3d}: block x, y at row 10, |estimate - truth|: own row 0 {errors[0]:.3f}, another's {errors[1]:.3f}")
