"""Evaluate a KUKA Diffuser with a warm start: DDIM from step S instead of pure noise at the top step.

    python results/kuka/probes/warm_start.py CHECKPOINT --start 70 [rediffuser eval options ...]

The quick Diffusers read the blocks' positions from x_t (every block stands still for many rows, so the rows of
x_t average to it) and not from the inpainted first row (``condition_use.py``); sampled from pure noise, their
blocks stand wherever the noise puts them. Here sampling starts at step S from the forward process of a plan that
stays at the conditioned state, ``x_S = sqrt(abar_S) * [s_0, s_0, ...] + sqrt(1 - abar_S) * noise`` (as SDEdit
starts from a guess), and then takes the DDIM steps of the schedule below S. Everything else is ``rediffuser eval``
(its options follow ``--start``; ``--sampler ddim`` is implied).
"""

import sys

import torch

from rediffuser.diffusion import gaussian
from rediffuser.diffusion.gaussian import GaussianDiffusion, SampleResult, apply_conditions, noise_like

checkpoint, flag, start, *rest = sys.argv[1:]
assert flag == "--start", "usage: warm_start.py CHECKPOINT --start S [eval options]"
start = int(start)


@torch.no_grad()
def warm_sample(self, conditions, generator, batch_size=None, horizon=None, sampler="ddim", steps=None, eta=0.0,
                guide=None, return_chain=False):  # fmt: skip
    schedule = [step for step in self.timesteps("ddim", steps) if step <= start]
    first = conditions[0]
    batch, horizon = first.shape[0], horizon or self.horizon
    abar = self.alphas_cumprod[schedule[0]]
    stay = first[:, None, :].expand(batch, horizon, first.shape[1])
    x = abar.sqrt() * stay + (1 - abar).sqrt() * noise_like(
        (batch, horizon, self.transition_dim), generator, first.device
    )
    x = apply_conditions(x, conditions, self.action_dim)
    for position, step in enumerate(schedule):
        t = torch.full((batch,), step, dtype=torch.long, device=first.device)
        t_prev = schedule[position + 1] if position + 1 < len(schedule) else -1
        x = apply_conditions(self._ddim_step(x, t, t_prev, conditions, 0.0, generator), conditions, self.action_dim)
    return SampleResult(x, None, None)


GaussianDiffusion.sample = warm_sample
assert gaussian.GaussianDiffusion.sample is warm_sample
from rediffuser.cli import main  # noqa: E402

sys.argv = ["rediffuser", "eval", "--checkpoint", checkpoint, "--env", "kuka-stacking-v0", "--sampler", "ddim", *rest]
main()
