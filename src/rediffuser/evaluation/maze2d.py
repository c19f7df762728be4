"""Maze2D evaluation as the reference does it: reset, plan ONCE at t = 0 from the observation to the target,
follow the plan with the open-loop controller for the full episode (300 / 600 / 800 steps), report the
D4RL-normalized score.

All episodes of a seed run in lockstep, so one planner call plans for every episode of the seed.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from rediffuser.envs.maze2d import GOAL_RADIUS, Maze2DEnv, canonical_env_name, normalized_score, parse_env_name
from rediffuser.evaluation.results import check_protocol, summarize_seeds
from rediffuser.planning.base import Plan, Planner
from rediffuser.planning.controllers import maze2d_follow_actions


def episode_seed(seed: int, episode: int) -> int:
    """The environment seed of ``episode`` under evaluation seed ``seed`` (disjoint from dataset seeds)."""
    return 1_000_000_007 + 100_003 * seed + episode


def goal_states(targets: np.ndarray) -> np.ndarray:
    """Goal conditions ``(target x, target y, 0, 0)`` of the plan's last state."""
    return np.concatenate([targets, np.zeros_like(targets)], axis=1)


def make_episodes(
    env_name: str, episodes: int, seed: int, multi_task: bool
) -> tuple[list[Maze2DEnv], np.ndarray, np.ndarray]:
    """Fresh environments reset for ``episodes`` episodes of ``seed``: the envs, start states and targets.

    The same arguments always give the same starts and targets, so planners can be compared on paired episodes.
    """
    maze, reward_type = parse_env_name(env_name)
    envs = [Maze2DEnv(maze, reward_type=reward_type, multi_task=multi_task) for _ in range(episodes)]
    starts = np.stack([env.reset(seed=episode_seed(seed, i))[0] for i, env in enumerate(envs)])
    targets = np.stack([env.target for env in envs])
    return envs, starts, targets


def execute_plans(env_name: str, envs: list[Maze2DEnv], starts: np.ndarray, plans: list[Plan]) -> dict[str, Any]:
    """Follow each plan with the open-loop controller for the full episode, all episodes in lockstep.

    Returns the per-episode raw returns, normalized scores, success (within the goal radius at the end),
    reached (within it at any step), final distances, targets, plan horizons and confidences, and the executed
    paths ``[N, T + 1, 2]`` (under ``"paths"``, not meant for JSON).
    """
    episodes = len(envs)
    targets = np.stack([env.target for env in envs])
    lengths = np.array([p.observations.shape[0] for p in plans])
    planned = np.zeros((episodes, lengths.max(), starts.shape[1]))
    for i, p in enumerate(plans):
        planned[i, : lengths[i]] = p.observations
    steps = envs[0].max_episode_steps
    states = starts.copy()
    paths = np.zeros((episodes, steps + 1, 2))
    paths[:, 0] = starts[:, :2]
    returns = np.zeros(episodes)
    reached = np.zeros(episodes, dtype=bool)
    for t in range(steps):
        actions = maze2d_follow_actions(planned, lengths, t, states)
        for i, env in enumerate(envs):
            obs, reward, _, _, info = env.step(actions[i])
            states[i] = obs
            returns[i] += reward
            reached[i] |= info["distance"] <= GOAL_RADIUS
        paths[:, t + 1] = states[:, :2]
    final_distance = np.linalg.norm(states[:, :2] - targets, axis=1)
    scores = np.asarray(normalized_score(canonical_env_name(env_name), returns), dtype=np.float64)
    success = final_distance <= GOAL_RADIUS
    return {
        "normalized_mean": float(scores.mean()),
        "normalized_scores": scores.round(4).tolist(),
        "raw_returns": returns.tolist(),
        "success_rate": float(success.mean()),
        "reached_rate": float(reached.mean()),
        "success": success.tolist(),
        "final_distance": final_distance.round(6).tolist(),
        "targets": targets.round(6).tolist(),
        "plan_horizons": lengths.tolist(),
        "confidences": [p.confidence for p in plans],
        "paths": paths,
    }


def rollout_seed(
    planner: Planner, env_name: str, episodes: int, seed: int, multi_task: bool
) -> tuple[dict[str, Any], list[Plan], np.ndarray, np.ndarray]:
    """Run ``episodes`` episodes of one seed in lockstep; return the seed's results, plans, paths and targets."""
    envs, starts, targets = make_episodes(env_name, episodes, seed, multi_task)
    generator = torch.Generator().manual_seed(seed)
    began = time.perf_counter()
    plans = planner.plan(starts, goal_states(targets), generator)
    plan_seconds = time.perf_counter() - began
    result = {"seed": seed, **execute_plans(env_name, envs, starts, plans)}
    paths = result.pop("paths")
    result["timing"] = {
        "plan_seconds": plan_seconds,
        "seconds_per_decision": plan_seconds / episodes,
        "seconds_per_episode": (time.perf_counter() - began) / episodes,
    }
    return result, plans, paths, targets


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
    """Evaluate ``planner`` on ``env_name`` over ``seeds`` x ``episodes``; optionally plot a few episodes."""
    check_protocol(episodes, seeds)
    env_name = canonical_env_name(env_name)
    per_seed = []
    first_seed_plots = None
    for seed in tqdm(seeds, desc=f"eval {env_name}", disable=not progress):
        result, plans, paths, targets = rollout_seed(planner, env_name, episodes, seed, multi_task)
        per_seed.append(result)
        if first_seed_plots is None:
            first_seed_plots = (plans, paths, targets)
    overall = summarize_seeds([r["normalized_scores"] for r in per_seed])
    overall["success_rate"] = float(np.mean([r["success_rate"] for r in per_seed]))
    overall["reached_rate"] = float(np.mean([r["reached_rate"] for r in per_seed]))
    overall["raw_return_mean"] = float(np.mean([np.mean(r["raw_returns"]) for r in per_seed]))
    payload = {
        "env": env_name,
        "multi_task": multi_task,
        "episodes": episodes,
        "seeds": list(seeds),
        "planner": planner.describe(),
        "overall": overall,
        "per_seed": per_seed,
        "timing": {
            "seconds_per_decision": float(np.mean([r["timing"]["seconds_per_decision"] for r in per_seed])),
            "seconds_per_episode": float(np.mean([r["timing"]["seconds_per_episode"] for r in per_seed])),
        },
    }
    if plot_path is not None and first_seed_plots is not None:
        from rediffuser.evaluation.plots import plot_episodes

        plot_episodes(env_name, *first_seed_plots, plot_path, n_plot, title=planner.describe()["planner"])
    return payload
