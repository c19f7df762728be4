"""How well a KUKA Diffuser denoises demonstration windows from home, per diffusion step.

    python results/kuka/probes/denoising_error.py CHECKPOINT [CHECKPOINT ...] [--dataset PATH]

Takes one window from home per 60th demonstration (67 windows), noises it to step t, inpaints row 0 and prints the
mean squared error (normalized units) of the model's x_0 estimate over all rows and numbers, per t. At t = 0 the
input is the window itself up to a noise of std sqrt(1 - abar_0): a model that denoises well is near 0 there.
"""

import argparse
from pathlib import Path

import numpy as np
import torch

from rediffuser.data.hdf5 import load_d4rl
from rediffuser.data.windows import WindowDataset
from rediffuser.evaluation.loading import load_diffusion_model

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("checkpoints", nargs="+")
parser.add_argument("--dataset", default=str(Path.home() / ".cache/rediffuser/datasets/kuka-stacking-n4000-s0.hdf5"))
args = parser.parse_args()
data = load_d4rl(args.dataset)
for checkpoint in args.checkpoints:
    diffusion, _ = load_diffusion_model(checkpoint, torch.device("cpu"))
    windows = WindowDataset(data, diffusion.horizon, "first", "limits", 300, max_start=0)
    x0 = windows.windows(np.arange(0, len(windows), 60)).trajectories
    top = diffusion.n_timesteps - 1
    generator = torch.Generator().manual_seed(0)
    errors = {}
    for t in sorted({0, round(0.1 * top), round(0.3 * top), round(0.6 * top), round(0.9 * top), top}):
        steps = torch.full((len(x0),), t, dtype=torch.long)
        noise = torch.randn(x0.shape, generator=generator)
        x_t = diffusion.sqrt_alphas_cumprod[t] * x0 + diffusion.sqrt_one_minus_alphas_cumprod[t] * noise
        x_t[:, 0] = x0[:, 0]
        with torch.inference_mode():
            estimate = diffusion.denoise(x_t, steps, {0: x0[:, 0]})
        errors[t] = float(((estimate - x0) ** 2).mean())
    print(f"{checkpoint}: x_0 MSE by t: " + ", ".join(f"{t}: {e:.4f}" for t, e in errors.items()))
