"""The plan object every planner returns, and the planner protocol the evaluation harness relies on."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import torch


@dataclass
class Plan:
    """One decision: the chosen trajectory (unnormalized) and everything that led to it.

    Attributes:
        observations: planned states ``[h, O]`` of the chosen candidate.
        actions: planned actions ``[h, A]`` (Maze2D's controller ignores them; locomotion executes the first).
        horizon: h, the number of planned steps.
        candidates: every candidate ``[K, H, A + O]`` (unnormalized) the choice was made from.
        chosen: index of the chosen candidate in ``candidates``.
        values: value of each candidate when value guidance was used.
        confidence: confidence c(tau) <= 0 of the chosen candidate, when a confidence model scored it.
        candidate_confidences: confidence of every candidate.
        seconds: wall time of this decision (its share of a batched call).
        info: planner-specific extras (e.g. the horizons tried).
    """

    observations: np.ndarray
    actions: np.ndarray
    horizon: int
    candidates: np.ndarray
    chosen: int = 0
    values: np.ndarray | None = None
    confidence: float | None = None
    candidate_confidences: np.ndarray | None = None
    seconds: float = 0.0
    info: dict[str, Any] = field(default_factory=dict)


class Planner(Protocol):
    """Plans for a batch of episodes at once (one model call for all of them)."""

    name: str

    def plan(self, observations: np.ndarray, goals: np.ndarray | None, generator: torch.Generator) -> list[Plan]:
        """Plans for ``observations`` ``[N, O]`` towards ``goals`` ``[N, O]`` (or ``None``), one per row."""
        ...

    def describe(self) -> dict[str, Any]:
        """The planner's settings, for result files."""
        ...
