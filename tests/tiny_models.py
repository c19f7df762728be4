"""Tiny models and decisions for the ReDiffuser tests (seconds on one core)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rediffuser.confidence.decisions import DecisionSet
from rediffuser.config import apply_overrides
from rediffuser.data.maze2d_generator import generate_maze2d
from rediffuser.envs.maze2d import goal_xy
from rediffuser.presets import diffuser_preset
from rediffuser.training.runs import prepare_diffuser_run


def train_tiny_umaze(folder: Path, steps: int = 40, seed: int = 0) -> Path:
    """A tiny umaze Diffuser (horizon 16, dim_mults (1, 2), 8 diffusion steps) trained for ``steps`` steps."""
    data, _ = generate_maze2d("maze2d-umaze-v1", size=30_000, seed=0, progress=False)
    overrides = [f"train.steps={steps}", f"train.save_every={steps}", f"train.seed={seed}"]
    config = apply_overrides(diffuser_preset("maze2d-umaze", "tiny"), overrides)
    run = prepare_diffuser_run(
        data, "maze2d-umaze-v1", "maze2d-umaze", config, folder, "cpu", goal_xy("umaze"), progress=False
    )
    run.trainer.fit()
    return folder


def straight_decisions(n_conditions: int = 64, horizon: int = 16, samples: int = 4, seed: int = 0) -> DecisionSet:
    """Straight constant-speed plans between random umaze starts and targets (a stand-in for a Diffuser's)."""
    rng = np.random.default_rng(seed)
    starts = np.concatenate([rng.uniform(0.5, 3.5, (n_conditions, 2)), rng.uniform(-1, 1, (n_conditions, 2))], 1)
    targets = np.concatenate([rng.uniform(0.5, 3.5, (n_conditions, 2)), np.zeros((n_conditions, 2))], 1)
    fraction = np.linspace(0.0, 1.0, horizon)[None, :, None]
    begin = np.repeat(starts[:, :2], samples, axis=0)[:, None]
    end = np.repeat(targets[:, :2], samples, axis=0)[:, None]
    positions = begin + fraction * (end - begin) + rng.normal(0, 0.02, (n_conditions * samples, horizon, 2))
    velocity = np.repeat((end - begin) / (horizon - 1), horizon, axis=1)
    states = np.concatenate([positions, velocity], axis=-1)
    states[:, -1] = np.repeat(targets, samples, axis=0)
    source = {"weights_sha256": "synthetic", "task": "maze2d-umaze"}
    return DecisionSet(states, starts, targets, "maze2d-umaze", source)
