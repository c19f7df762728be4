"""Maze2D evaluation as the reference does it (plan once at t = 0, follow the plan for the full episode,
D4RL-normalized score), through the one rollout harness; and the paired-episode helpers of the Maze2D
experiments."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from rediffuser.envs.maze2d_control import Maze2DEpisodes, episode_seed, goal_states
from rediffuser.evaluation.harness import evaluate, follow_plans
from rediffuser.planning.base import Plan, Planner

__all__ = ["episode_seed", "evaluate_maze2d", "execute_plans", "goal_states", "make_episodes"]


def make_episodes(
    env_name: str, episodes: int, seed: int, multi_task: bool, first: int = 0
) -> tuple[Maze2DEpisodes, np.ndarray, np.ndarray]:
    """A fresh batch of episodes ``first .. first + episodes - 1`` of ``seed``, their start states and their
    targets (the same for the same arguments)."""
    batch = Maze2DEpisodes(env_name, episodes, seed, multi_task, first=first)
    return batch, batch.starts.copy(), batch.targets.copy()


def execute_plans(batch: Maze2DEpisodes, plans: list[Plan]) -> dict[str, Any]:
    """Follow each plan with the open-loop controller for the full episode; the batch's results plus the plan
    horizons, confidences and the executed paths ``[N, T + 1, 2]`` (under ``"paths"``, not meant for JSON)."""
    follow_plans(batch, plans)
    return {
        **batch.results(),
        "plan_horizons": [p.observations.shape[0] for p in plans],
        "confidences": [p.confidence for p in plans],
        "paths": batch.executed_paths(),
    }


def evaluate_maze2d(
    planner: Planner,
    env_name: str,
    episodes: int,
    seeds: list[int],
    multi_task: bool = False,
    progress: bool = True,
    plot_path: str | Path | None = None,
    n_plot: int = 6,
) -> dict[str, Any]:
    """:func:`rediffuser.evaluation.harness.evaluate` on a Maze2D environment."""
    return evaluate(planner, env_name, episodes, seeds, multi_task, progress, plot_path, n_plot)
