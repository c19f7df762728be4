"""Build a planner from checkpoints for a given environment (with the checks that they belong together)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import torch

from rediffuser.data.normalizers import normalizer_from_dict
from rediffuser.diffusion.gaussian import Sampler
from rediffuser.errors import ConfigError
from rediffuser.planning.base import Planner
from rediffuser.planning.diffuser import DiffuserPlanner
from rediffuser.planning.rediffuser import PAPER_BETA, load_rediffuser_planner
from rediffuser.planning.selection import check_beta
from rediffuser.presets import require_task_dims
from rediffuser.training.runs import load_diffusion_model

PLANNERS = ("diffuser", "rediffuser", "bc")


@dataclass
class ConfidenceOptions:
    """How the ``rediffuser`` planner uses its confidence model (see :class:`ReDiffuserPlanner`)."""

    checkpoint: str | Path | None = None
    beta: float | None = None
    p: float | None = None
    horizon_gap: int | None = None
    samples_per_horizon: int = 16
    selection: str = "reference"

    def __post_init__(self) -> None:  # checked before any checkpoint is read
        check_beta(self.beta, self.selection)
        if self.p is not None and not (math.isfinite(self.p) and 0.0 <= self.p <= 1.0):
            raise ConfigError(f"--p (the horizon discount power) must be in [0, 1], got {self.p}")
        if self.samples_per_horizon < 1:
            raise ConfigError(f"--samples-per-horizon must be at least 1, got {self.samples_per_horizon}")


def env_task(env_name: str) -> str:
    """The task family an environment belongs to (``maze2d-umaze-v1`` -> ``maze2d-umaze``)."""
    from rediffuser.envs.maze2d import parse_env_name

    maze, _ = parse_env_name(env_name)
    return f"maze2d-{maze}"


def build_planner(
    planner: str,
    checkpoint: str | Path,
    env_name: str,
    device: torch.device,
    sampler: Sampler = "ddpm",
    steps: int | None = None,
    n_candidates: int = 1,
    confidence: ConfidenceOptions | None = None,
) -> Planner:
    """The named planner over the checkpoint's model; refuses a checkpoint trained for another task.

    ``rediffuser`` wraps the Diffuser planner with the confidence model ``confidence.checkpoint``.
    """
    if planner not in PLANNERS:
        raise ConfigError(f"unknown planner '{planner}'; choose one of {', '.join(PLANNERS)}")
    diffusion, meta = load_diffusion_model(checkpoint, device)
    task = env_task(env_name)
    if meta.get("task") != task:
        raise ConfigError(
            f"the checkpoint was trained for '{meta.get('task')}', not for {env_name} ({task}); "
            "pass a checkpoint trained on this maze's dataset"
        )
    dataset = meta["dataset"]
    require_task_dims(task, dataset["observation_dim"], dataset["action_dim"], f"the checkpoint {checkpoint}")
    normalizer = normalizer_from_dict(meta["normalizer"])
    diffuser = DiffuserPlanner(diffusion, normalizer, n_candidates=n_candidates, sampler=sampler, steps=steps)
    if planner == "diffuser":
        return diffuser
    options = confidence or ConfidenceOptions()
    if options.checkpoint is None:
        raise ConfigError("the rediffuser planner needs a confidence model: pass --confidence DIR")
    return load_rediffuser_planner(
        diffuser,
        options.checkpoint,
        task,
        beta=PAPER_BETA if options.beta is None else options.beta,
        p=options.p,
        horizon_gap=options.horizon_gap,
        samples_per_horizon=options.samples_per_horizon,
        selection=options.selection,
    )
