"""The episode batch: what the rollout harness (:mod:`rediffuser.evaluation.harness`) steps, one per task family.

Every planner plans for a whole batch of episodes in one call, so evaluation runs the episodes of a seed in
lockstep. A task's environment provides a class with this interface (Maze2D: :class:`Maze2DEpisodes`, locomotion:
:class:`LocomotionEpisodes`), named by the task's ``episodes`` entry point.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np


class EpisodeBatch(Protocol):
    """Episodes stepped in lockstep.

    Attributes:
        env_name: the canonical environment name (as result files report it).
        observations: the current observations ``[N, O]`` (updated by :meth:`step`).
        goals: goal states ``[N, O]`` for goal-conditioned tasks, else None.
        running: which episodes are still running ``[N]``.
        max_steps: the episode length limit.
    """

    env_name: str
    observations: np.ndarray
    goals: np.ndarray | None
    running: np.ndarray
    max_steps: int

    def step(self, rows: np.ndarray, actions: np.ndarray) -> None:
        """Apply ``actions`` ``[len(rows), A]`` to the episodes ``rows``."""
        ...

    def results(self) -> dict[str, Any]:
        """JSON-ready per-episode results: at least ``raw_returns``, ``normalized_scores`` and ``success_rate``."""
        ...
