"""Acting on confidence: when the chosen decision's confidence is below a threshold, draw more candidates.

For the episodes whose plan has ``c(tau) < threshold``, another round of candidates is proposed (every horizon,
``samples_per_horizon`` more each) and the selection rule runs again over the enlarged set, up to ``max_rounds``
extra rounds. Plans still below the threshold are flagged ``info["low_confidence"] = True`` so that a caller can
abstain or hand over. ``info["fallback_rounds"]`` counts the extra rounds an episode used.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import torch

from rediffuser import randomness
from rediffuser.errors import ConfigError
from rediffuser.planning.base import Plan
from rediffuser.planning.rediffuser import Proposals, ReDiffuserPlanner


def merge_proposals(first: Proposals, extra: Proposals, rows: np.ndarray) -> Proposals:
    """``first`` restricted to ``rows``, with ``extra``'s candidates (same rows, same horizons) appended."""

    def join(a: np.ndarray | None, b: np.ndarray | None) -> np.ndarray | None:
        return None if a is None or b is None else np.concatenate([a[rows], b], axis=1)

    return Proposals(
        candidates=[join(a, b) for a, b in zip(first.candidates, extra.candidates, strict=True)],  # type: ignore[misc]
        values=[join(a, b) for a, b in zip(first.values, extra.values, strict=True)],
        distances=np.concatenate([first.distances[rows], extra.distances], axis=2),
        seconds=first.seconds + extra.seconds,
        scoring_seconds=first.scoring_seconds + extra.scoring_seconds,
    )


class ConfidenceFallback:
    """Wrap a :class:`ReDiffuserPlanner`: re-plan low-confidence decisions with more candidates.

    Args:
        planner: the adaptive-horizon planner.
        threshold: confidence ``c(tau)`` below which a decision gets more candidates (e.g. a low percentile of the
            confidences of the historical decisions).
        max_rounds: the budget of extra proposal rounds.
    """

    name = "rediffuser-fallback"

    def __init__(self, planner: ReDiffuserPlanner, threshold: float, max_rounds: int = 2) -> None:
        if max_rounds < 0:
            raise ConfigError(f"max_rounds must be at least 0, got {max_rounds}")
        self.planner = planner
        self.threshold = float(threshold)
        self.max_rounds = max_rounds

    def describe(self) -> dict[str, Any]:
        return {
            **self.planner.describe(),
            "planner": self.name,
            "fallback": {"threshold": self.threshold, "max_rounds": self.max_rounds},
        }

    def plan(self, observations: np.ndarray, goals: np.ndarray | None, generator: torch.Generator) -> list[Plan]:
        """Plans as the wrapped planner makes them (goals on goal-conditioned tasks, else None), improved."""
        began = time.perf_counter()
        observations = np.atleast_2d(observations)
        goals = None if goals is None else np.atleast_2d(goals)
        current = self.planner.propose(observations, goals, generator)
        plans = self.improve(observations, goals, current, self.planner.choose(current, generator), generator)
        seconds = (time.perf_counter() - began) / len(plans)
        for plan in plans:
            plan.seconds = seconds
        return plans

    def improve(
        self,
        observations: np.ndarray,
        goals: np.ndarray | None,
        current: Proposals,
        plans: list[Plan],
        generator: torch.Generator,
    ) -> list[Plan]:
        """Give the low-confidence ``plans`` (chosen from ``current``) extra rounds of candidates; flag the rest."""
        plans = list(plans)
        rounds = np.zeros(len(plans), dtype=int)
        active = np.arange(len(plans))  # the episodes ``current`` holds proposals for, in its row order
        for _ in range(self.max_rounds):
            still = np.array([row for row, i in enumerate(active) if (plans[i].confidence or 0.0) < self.threshold])
            if still.size == 0:
                break
            active = active[still]
            streams = randomness.subset(generator, active)  # each episode keeps drawing from its own stream
            extra = self.planner.propose(observations[active], None if goals is None else goals[active], streams)
            current = merge_proposals(current, extra, still)
            for episode, plan in zip(active, self.planner.choose(current, streams), strict=True):
                plans[episode] = plan
                rounds[episode] += 1
        for plan, used in zip(plans, rounds, strict=True):
            plan.info["fallback_rounds"] = int(used)
            plan.info["low_confidence"] = bool((plan.confidence or 0.0) < self.threshold)
        return plans
