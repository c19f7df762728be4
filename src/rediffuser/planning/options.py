"""Every setting of a planner, in one validated object (the command line builds one, the library takes one)."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from rediffuser.diffusion.gaussian import SAMPLERS
from rediffuser.diffusion.networks import CONV_ALGORITHMS
from rediffuser.errors import ConfigError
from rediffuser.hardware import check_precision
from rediffuser.planning.diffuser import check_elite
from rediffuser.planning.selection import SELECTIONS, check_beta, check_expected_action
from rediffuser.tasks import Task


@dataclass(frozen=True)
class GuideOptions:
    """Value guidance of the Diffuser's samples (Diffuser Sec. 3.2).

    ``scale`` and ``t_stopgrad`` left ``None`` take the dataset's published settings
    (:meth:`rediffuser.tasks.Task.planning_defaults`: scale 0.1 and t_stopgrad 2 for most; HalfCheetah 0.001 and 4;
    hopper-medium-expert 0.0001 and 4; hopper-medium-replay scale 1.0).
    """

    scale: float | None = None
    n_guide_steps: int = 2
    t_stopgrad: int | None = None
    scale_grad_by_std: bool = False

    def __post_init__(self) -> None:
        if self.scale is not None and not (math.isfinite(self.scale) and self.scale >= 0):
            raise ConfigError(f"--guide-scale must be a number >= 0, got {self.scale}")
        if self.n_guide_steps < 0 or (self.t_stopgrad is not None and self.t_stopgrad < 0):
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
        beta: the confidence proportion of Eq. 9, or Eq. 11's scaling in value-embedded planning (``None``: the
            task's, 20 for Maze2D and KUKA; the dataset's scaling for locomotion).
        p: the power of the horizon discount alpha(h) = (h / H)^p of Eq. 9 (``None``: the task's).
        horizon_gap: the gap between candidate horizons (``None``: the confidence model's).
        samples_per_horizon: K, candidates per horizon and episode (``rediffuser``; ``None``: the task's, 16 for
            Maze2D, 8 for KUKA, 64 for locomotion).
        selection: the rule that picks one candidate (:data:`~rediffuser.planning.selection.SELECTIONS`;
            ``None``: the task's, ``reference`` for Maze2D, ``reference-softmax`` for KUKA, ``guidance`` for
            locomotion, i.e. softmax(-scaling d) over the top k).
        top_k: keep only the ``top_k`` candidates by value before the confidence chooses (value-embedded
            planning, Sec. 3.3.2; needs ``value``; ``None`` with a value model: the dataset's).
        precision: ``fp32``, ``bf16`` (autocast) or ``auto`` (:func:`rediffuser.hardware.resolve_precision`).
        compile: ``torch.compile`` the denoiser (and the value network) before planning.
        conv: the denoiser's kernel-5 convolutions, ``direct`` (PyTorch's), ``winograd`` (F(4, 5), fewer
            multiplications; :func:`rediffuser.diffusion.networks.winograd_conv1d`; equal up to float32 rounding)
            or ``auto`` (on CPUs the faster of the two, measured on the model when the planner is built; direct on
            GPUs); ``direct`` by default, the numerics every committed result ran with.
        elite: the Diffuser planner executes the mean first action of the ``elite`` best candidates by value
            (:func:`rediffuser.planning.diffuser.elite_mean_action`; beyond the paper); 1: the best one's.
        expected_action: the ``rediffuser`` planner executes the first action averaged under its selection rule's
            probabilities (value-embedded planning: the top k weighted by Eq. 11's ``exp(-scaling d)``) instead of
            the drawn candidate's (beyond the paper; needs a sampling rule and beta > 0).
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
    samples_per_horizon: int | None = None
    selection: str | None = None
    top_k: int | None = None
    precision: str = "fp32"
    compile: bool = False
    conv: str = "direct"
    elite: int = 1
    expected_action: bool = False

    def __post_init__(self) -> None:  # checked before any checkpoint is read
        if self.sampler not in SAMPLERS:
            raise ConfigError(f"unknown sampler '{self.sampler}'; choose one of {', '.join(SAMPLERS)}")
        if self.steps is not None and self.steps < 1:
            raise ConfigError(f"--sampling-steps must be at least 1, got {self.steps}")
        check_precision(self.precision)
        if self.conv not in CONV_ALGORITHMS:
            raise ConfigError(f"unknown --conv '{self.conv}'; choose one of {', '.join(CONV_ALGORITHMS)}")
        if self.candidates < 1:
            raise ConfigError(f"--candidates must be at least 1, got {self.candidates}")
        check_elite(self.elite, self.candidates, has_value=self.value is not None)
        if self.selection is not None and self.selection not in SELECTIONS:
            raise ConfigError(f"unknown selection rule '{self.selection}'; choose one of {', '.join(SELECTIONS)}")
        if self.selection is not None:
            check_beta(self.beta, self.selection)
        if self.expected_action:
            check_expected_action(self.selection, self.beta)
        if self.p is not None and not (math.isfinite(self.p) and 0.0 <= self.p <= 1.0):
            raise ConfigError(f"--p (the horizon discount power) must be in [0, 1], got {self.p}")
        if self.samples_per_horizon is not None and self.samples_per_horizon < 1:
            raise ConfigError(f"--samples-per-horizon must be at least 1, got {self.samples_per_horizon}")
        if self.horizon_gap is not None and self.horizon_gap < 1:
            raise ConfigError(f"--horizon-gap must be at least 1, got {self.horizon_gap}")
        if self.top_k is not None:
            if self.top_k < 1 or (self.samples_per_horizon is not None and self.top_k > self.samples_per_horizon):
                raise ConfigError(
                    f"--top-k must be in [1, --samples-per-horizon = {self.samples_per_horizon}], got {self.top_k}"
                )
            if self.value is None:
                raise ConfigError("--top-k ranks candidates by value: pass a value model with --value RUN")

    def with_(self, **changes: Any) -> PlannerOptions:
        """A copy with ``changes`` applied (and validated)."""
        return replace(self, **changes)

    def resolved(self, task: Task, dataset_name: str, confidence_planner: bool = False) -> PlannerOptions:
        """Every ``None`` setting replaced by the task's and the dataset's published one.

        Value guidance takes the dataset's scale and t_stopgrad; the confidence planner the task's K and rule,
        and, with a value model on a task with value-embedded planning, the dataset's top k and scaling (beta).
        """
        defaults = task.planning_defaults(dataset_name)
        guide = replace(
            self.guide,
            scale=defaults.guide_scale if self.guide.scale is None else self.guide.scale,
            t_stopgrad=defaults.t_stopgrad if self.guide.t_stopgrad is None else self.guide.t_stopgrad,
        )
        changes: dict[str, Any] = {"guide": guide}
        if confidence_planner:
            embedded = self.value is not None and defaults.top_k is not None
            changes["samples_per_horizon"] = self.samples_per_horizon or task.confidence.samples_per_horizon
            changes["selection"] = self.selection or task.confidence.selection
            if embedded and self.top_k is None:
                changes["top_k"] = min(defaults.top_k, changes["samples_per_horizon"])  # type: ignore[type-var]
            if embedded and self.beta is None:
                changes["beta"] = defaults.scaling
        return replace(self, **changes)
