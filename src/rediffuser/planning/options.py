"""Every setting of a planner, in one validated object (the command line builds one, the library takes one)."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from rediffuser.diffusion.gaussian import SAMPLERS
from rediffuser.errors import ConfigError
from rediffuser.hardware import PRECISIONS
from rediffuser.planning.selection import SELECTIONS, check_beta


@dataclass(frozen=True)
class GuideOptions:
    """Value guidance of the Diffuser's samples (Diffuser Sec. 3.2; defaults of the released locomotion models:
    scale 0.1, 2 guide steps, no guidance below t = 2; HalfCheetah scale 0.001 and t_stopgrad 4)."""

    scale: float = 0.1
    n_guide_steps: int = 2
    t_stopgrad: int = 2
    scale_grad_by_std: bool = False

    def __post_init__(self) -> None:
        if not (math.isfinite(self.scale) and self.scale >= 0):
            raise ConfigError(f"--guide-scale must be a number >= 0, got {self.scale}")
        if self.n_guide_steps < 0 or self.t_stopgrad < 0:
            raise ConfigError(
                f"--guide-steps and --t-stopgrad must be >= 0, got {self.n_guide_steps} and {self.t_stopgrad}"
            )


@dataclass(frozen=True)
class PlannerOptions:
    """How a planner samples and decides.

    Attributes:
        sampler: ``ddpm`` (every diffusion step), ``ddim`` or ``dpm++2m`` (``steps`` model calls).
        steps: DDIM / DPM-Solver++ steps (``None``: every step).
        candidates: samples per decision of the Diffuser planner; with a value model the highest-value one is
            executed (locomotion: 64), without one the first.
        value: a value run or checkpoint: guides the samples and ranks the candidates by value.
        guide: the value-guidance settings.
        confidence: a confidence (RND) run or checkpoint (the ``rediffuser`` planner).
        beta: the confidence proportion of Eq. 9 (``None``: the task's, 20 for Maze2D and KUKA).
        p: the power of the horizon discount alpha(h) = (h / H)^p of Eq. 9 (``None``: the task's).
        horizon_gap: the gap between candidate horizons (``None``: the confidence model's).
        samples_per_horizon: K, candidates per horizon and episode (``rediffuser``).
        selection: the rule that picks one candidate (:data:`~rediffuser.planning.selection.SELECTIONS`).
        top_k: keep only the ``top_k`` candidates by value before the confidence chooses (value-embedded
            planning, Sec. 3.3.2; needs ``value``).
        precision: ``fp32``, ``bf16`` (autocast) or ``auto`` (:func:`rediffuser.hardware.resolve_precision`).
        compile: ``torch.compile`` the denoiser (and the value network) before planning.
    """

    sampler: str = "ddpm"
    steps: int | None = None
    candidates: int = 1
    value: str | Path | None = None
    guide: GuideOptions = GuideOptions()
    confidence: str | Path | None = None
    beta: float | None = None
    p: float | None = None
    horizon_gap: int | None = None
    samples_per_horizon: int = 16
    selection: str = "reference"
    top_k: int | None = None
    precision: str = "fp32"
    compile: bool = False

    def __post_init__(self) -> None:  # checked before any checkpoint is read
        if self.sampler not in SAMPLERS:
            raise ConfigError(f"unknown sampler '{self.sampler}'; choose one of {', '.join(SAMPLERS)}")
        if self.steps is not None and self.steps < 1:
            raise ConfigError(f"--sampling-steps must be at least 1, got {self.steps}")
        if self.precision not in PRECISIONS:
            raise ConfigError(f"unknown --precision '{self.precision}'; choose one of {', '.join(PRECISIONS)}")
        if self.candidates < 1:
            raise ConfigError(f"--candidates must be at least 1, got {self.candidates}")
        if self.selection not in SELECTIONS:
            raise ConfigError(f"unknown selection rule '{self.selection}'; choose one of {', '.join(SELECTIONS)}")
        check_beta(self.beta, self.selection)
        if self.p is not None and not (math.isfinite(self.p) and 0.0 <= self.p <= 1.0):
            raise ConfigError(f"--p (the horizon discount power) must be in [0, 1], got {self.p}")
        if self.samples_per_horizon < 1:
            raise ConfigError(f"--samples-per-horizon must be at least 1, got {self.samples_per_horizon}")
        if self.horizon_gap is not None and self.horizon_gap < 1:
            raise ConfigError(f"--horizon-gap must be at least 1, got {self.horizon_gap}")
        if self.top_k is not None:
            if self.top_k < 1 or self.top_k > self.samples_per_horizon:
                raise ConfigError(
                    f"--top-k must be in [1, --samples-per-horizon = {self.samples_per_horizon}], got {self.top_k}"
                )
            if self.value is None:
                raise ConfigError("--top-k ranks candidates by value: pass a value model with --value RUN")

    def with_(self, **changes: Any) -> PlannerOptions:
        """A copy with ``changes`` applied (and validated)."""
        return replace(self, **changes)
