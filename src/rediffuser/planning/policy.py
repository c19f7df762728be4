"""A reactive policy (behaviour cloning, a behaviour actor) seen as a planner of one-step plans, so that it runs
through the same rollout harness as the Diffuser planners."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from rediffuser.planning.base import Plan


class PolicyPlanner:
    """Plans of horizon 1: the action ``act(observations)`` for each row; the goal is ignored.

    Args:
        act: batched ``act(observations [N, O]) -> actions [N, A]`` (NumPy in, NumPy out).
        description: what :meth:`describe` reports (e.g. the checkpoint's dataset and step).
    """

    def __init__(self, act: Callable[[np.ndarray], np.ndarray], description: dict[str, Any], name: str = "bc") -> None:
        self.act = act
        self.name = name
        self.description = {"planner": name, **description}

    def describe(self) -> dict[str, Any]:
        return dict(self.description)

    def plan(self, observations: np.ndarray, goals: np.ndarray | None, generator: torch.Generator) -> list[Plan]:
        began = time.perf_counter()
        observations = np.atleast_2d(observations)
        actions = np.asarray(self.act(observations))
        seconds = (time.perf_counter() - began) / len(observations)
        return [
            Plan(
                observations=row[None],
                actions=action[None],
                horizon=1,
                candidates=np.concatenate([action, row])[None, None],
                seconds=seconds,
            )
            for row, action in zip(observations, actions, strict=True)
        ]
