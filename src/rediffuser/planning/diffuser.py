"""The Diffuser planner (Janner et al., 2022): sample candidate trajectories that start at the observation (and
end at the goal, for goal-reaching tasks), optionally value-guided, and pick one per episode."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import torch

from rediffuser.data.normalizers import Normalizer
from rediffuser.diffusion.gaussian import GaussianDiffusion, Guide, Sampler, SampleResult, apply_conditions
from rediffuser.diffusion.networks import choose_conv_algorithm, resolve_conv_algorithm, set_conv_algorithm
from rediffuser.errors import ConfigError
from rediffuser.hardware import autocast, resolve_precision
from rediffuser.planning.base import Plan

# ``conv="auto"`` choices measured in this process: (model class, parameter shapes, rows, horizon, device) ->
# (algorithm, best milliseconds of each algorithm)
_CONV_CHOICES: dict[tuple[Any, ...], tuple[str, dict[str, float]]] = {}


class DiffuserPlanner:
    """Plans by inpainting-conditioned sampling from a trained :class:`GaussianDiffusion`.

    Args:
        diffusion: the trained model (EMA weights).
        normalizer: the normalizer of the model's ``[action, observation]`` rows.
        n_candidates: samples per episode; with a guide the highest-value one is chosen, else the first.
        sampler: ``"ddpm"`` or ``"ddim"``; ``steps`` for DDIM.
        horizon: planning horizon (default: the training horizon).
        guide: value guidance settings (locomotion).
        precision: ``fp32`` or ``bf16`` (autocast while sampling; results are fp32); ``auto`` is fp32 here, where no
            task's bf16 check is known (:func:`rediffuser.evaluation.loading.build_planner` resolves it per task).
        conv: the denoiser's convolution algorithm, ``direct``, ``winograd`` or ``auto``: on CPUs the faster of the
            two for one denoiser call of ``n_candidates`` rows, measured here once
            (:func:`~rediffuser.diffusion.networks.choose_conv_algorithm`; the times in ``conv_measured_ms``);
            the resolved one is recorded.
        elite: the first planned action is the mean first action of the ``elite`` best candidates by value
            (:func:`elite_mean_action`; needs a guide); 1: the best candidate's own, as the paper.
    """

    name = "diffuser"

    def __init__(
        self,
        diffusion: GaussianDiffusion,
        normalizer: Normalizer,
        n_candidates: int = 1,
        sampler: Sampler = "ddpm",
        steps: int | None = None,
        horizon: int | None = None,
        guide: Guide | None = None,
        precision: str = "fp32",
        conv: str = "direct",
        elite: int = 1,
    ) -> None:
        if n_candidates < 1:
            raise ConfigError(f"n_candidates must be at least 1, got {n_candidates}")
        check_elite(elite, n_candidates, has_value=guide is not None)
        self.elite = elite
        self.diffusion = diffusion
        self.normalizer = normalizer
        self.state_normalizer = normalizer.select(slice(diffusion.action_dim, None))
        self.n_candidates = n_candidates
        self.sampler = sampler
        self.steps = steps
        self.horizon = diffusion.horizon if horizon is None else horizon
        self.guide = guide
        self.precision = resolve_precision(precision, self.device, quality_checked=False)  # no task known here
        diffusion.timesteps(sampler, steps)  # validate the sampler settings up front
        self.conv_measured_ms: dict[str, float] | None = None
        self.conv = resolve_conv_algorithm(conv, self.device)  # set on the (possibly shared) model at every call
        if self.conv == "auto":
            self.conv = self._measure_conv()

    def _measure_conv(self) -> str:
        """``auto`` on a CPU: Winograd never runs under bf16 autocast, so ``direct`` there; otherwise time one
        denoiser call of ``n_candidates`` rows at the top diffusion step both ways (a fixed input). Measured once per
        process for a shape (:data:`_CONV_CHOICES`), so that planners of one model, and runs compared within one
        process, plan with the same numerics."""
        if self.precision == "bf16":
            return "direct"
        diffusion = self.diffusion
        rows = self.n_candidates
        shapes = tuple(tuple(p.shape) for p in diffusion.model.parameters())
        key = (type(diffusion.model).__name__, shapes, rows, self.horizon, str(self.device))
        if key not in _CONV_CHOICES:
            generator = torch.Generator(self.device).manual_seed(0)
            x = torch.randn(rows, self.horizon, diffusion.transition_dim, generator=generator, device=self.device)
            t = torch.full((rows,), diffusion.n_timesteps - 1, dtype=torch.long, device=self.device)
            conditions = {0: x[:, 0, diffusion.action_dim :]}
            _CONV_CHOICES[key] = choose_conv_algorithm(diffusion.model, lambda: diffusion.network(x, t, conditions))
        chosen, self.conv_measured_ms = _CONV_CHOICES[key]
        return chosen

    @property
    def device(self) -> torch.device:
        return self.diffusion.betas.device

    def describe(self) -> dict[str, Any]:
        return {
            "planner": self.name,
            "n_candidates": self.n_candidates,
            "sampler": self.sampler,
            "steps": self.steps or self.diffusion.n_timesteps,
            "horizon": self.horizon,
            "guided": self.guide is not None,
            "guide": None
            if self.guide is None
            else {
                "scale": self.guide.scale,
                "n_guide_steps": self.guide.n_guide_steps,
                "t_stopgrad": self.guide.t_stopgrad,
                "scale_by_variance": self.guide.scale_by_variance,
            },
            "precision": self.precision,
            "conv": self.conv,
            "elite": self.elite,
        }

    def conditions(self, observations: np.ndarray, goals: np.ndarray | None, horizon: int) -> dict[int, torch.Tensor]:
        """Normalized inpainting conditions ``{0: s, horizon - 1: goal}``, each row repeated per candidate."""

        def prepare(states: np.ndarray) -> torch.Tensor:
            normalized = np.asarray(self.state_normalizer.normalize(np.asarray(states, np.float32)), np.float32)
            tensor = torch.from_numpy(normalized).to(self.device)
            return tensor.repeat_interleave(self.n_candidates, dim=0)

        conditions = {0: prepare(observations)}
        if goals is not None:
            conditions[horizon - 1] = prepare(goals)
        return conditions

    def sample(
        self, observations: np.ndarray, goals: np.ndarray | None, generator: torch.Generator, horizon: int | None = None
    ) -> SampleResult:
        """Sample ``n_candidates`` normalized trajectories per episode (one batched model call)."""
        horizon = self.horizon if horizon is None else horizon
        conditions = self.conditions(observations, goals, horizon)
        set_conv_algorithm(self.diffusion.model, self.conv)
        with autocast(self.precision, self.device):
            result = self.diffusion.sample(
                conditions,
                generator,
                horizon=horizon,
                sampler=self.sampler,
                steps=self.steps,
                guide=self.guide,
            )
        if self.precision == "bf16":  # fp32 out, the conditions exact again (bf16 rounds what it touches)
            result.trajectories = apply_conditions(result.trajectories.float(), conditions, self.diffusion.action_dim)
        result.values = None if result.values is None else result.values.float()
        return result

    def unnormalize(self, trajectories: torch.Tensor) -> np.ndarray:
        """Normalized ``[..., H, A + O]`` trajectories back to environment units, as numpy."""
        return np.asarray(self.normalizer.unnormalize(trajectories.detach().cpu().float()).numpy())

    def plan(self, observations: np.ndarray, goals: np.ndarray | None, generator: torch.Generator) -> list[Plan]:
        """One plan per row of ``observations`` (``[N, O]``), towards ``goals`` when given."""
        observations = np.atleast_2d(observations)
        goals = None if goals is None else np.atleast_2d(goals)
        start = time.perf_counter()
        result = self.sample(observations, goals, generator)
        chosen = result.best_per_group(self.n_candidates).cpu().numpy()
        trajectories = self.unnormalize(result.trajectories)
        values = None if result.values is None else result.values.detach().cpu().numpy()
        seconds = (time.perf_counter() - start) / len(observations)
        plans = []
        action_dim = self.diffusion.action_dim
        for episode, index in enumerate(chosen):
            group = slice(episode * self.n_candidates, (episode + 1) * self.n_candidates)
            best = trajectories[index]
            actions = best[:, :action_dim].copy()
            if self.elite > 1 and values is not None:
                actions[0] = elite_mean_action(trajectories[group, 0, :action_dim], values[group], self.elite)
            plans.append(
                Plan(
                    observations=best[:, action_dim:],
                    actions=actions,
                    horizon=self.horizon,
                    candidates=trajectories[group],
                    chosen=int(index - group.start),
                    values=None if values is None else values[group],
                    seconds=seconds,
                )
            )
        return plans


def check_elite(elite: int, n_candidates: int, has_value: bool) -> None:
    """Refuse an elite size outside ``[1, n_candidates]``, or above 1 without values to rank by."""
    if not 1 <= elite <= n_candidates:
        raise ConfigError(f"--elite must be in [1, --candidates = {n_candidates}], got {elite}")
    if elite > 1 and not has_value:
        raise ConfigError("--elite averages the best candidates by value: pass a value model with --value RUN")


def elite_mean_action(first_actions: np.ndarray, values: np.ndarray, elite: int) -> np.ndarray:
    """The mean of the first actions ``[K, A]`` of the ``elite`` candidates with the highest ``values`` ``[K]``.

    The elite mean of the cross-entropy method and of MPPI (Williams et al. 2017, "Information Theoretic MPC for
    Model-Based Reinforcement Learning"), with uniform weights: the executed action keeps the value ranking's
    preference while its sampling noise, that of the behaviour policy the Diffuser imitates, falls by up to
    sqrt(elite). Ties keep the candidates' order; ``elite = 1`` is the best candidate's first action exactly.
    """
    best = np.argsort(-np.asarray(values), kind="stable")[:elite]
    return np.asarray(first_actions)[best].mean(axis=0)
