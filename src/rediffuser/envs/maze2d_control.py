"""Diffuser's open-loop Maze2D controller and the Maze2D episode batch of the rollout harness."""

from __future__ import annotations

from typing import Any

import numpy as np

from rediffuser.envs.maze2d import (
    GOAL_RADIUS,
    Maze2DEnv,
    canonical_env_name,
    normalized_score,
    parse_env_name,
    plan_crosses_wall,
)


def maze2d_follow_actions(plans: np.ndarray, lengths: np.ndarray, t: int, states: np.ndarray) -> np.ndarray:
    """Diffuser's open-loop Maze2D controller, vectorised over episodes.

    At step ``t`` each episode aims at its plan's next state ``w = plan[t + 1]``:
    ``action = (w_xy - xy) + (w_v - v)``; once the plan is used up it aims at the plan's last position with zero
    velocity. The environment clips the action to [-1, 1].

    Args:
        plans: planned states ``[N, H, 4]``; rows past an episode's length are ignored.
        lengths: the number of valid planned states per episode ``[N]``.
        t: the current environment step.
        states: current observations ``[N, 4]``.
    """
    lengths = np.asarray(lengths)
    index = np.minimum(t + 1, lengths - 1)
    waypoints = plans[np.arange(len(plans)), index].copy()
    waypoints[t + 1 > lengths - 1, 2:] = 0.0
    return (waypoints[:, :2] - states[:, :2]) + (waypoints[:, 2:4] - states[:, 2:4])


def episode_seed(seed: int, episode: int) -> int:
    """The environment seed of ``episode`` under evaluation seed ``seed`` (disjoint from dataset seeds)."""
    return 1_000_000_007 + 100_003 * seed + episode


def goal_states(targets: np.ndarray) -> np.ndarray:
    """Goal conditions ``(target x, target y, 0, 0)`` of the plan's last state."""
    return np.concatenate([targets, np.zeros_like(targets)], axis=1)


class Maze2DEpisodes:
    """``episodes`` Maze2D episodes of evaluation seed ``seed``, stepped in lockstep (an episode batch).

    The same arguments always give the same starts and targets, so planners compare on paired episodes; ``first``
    numbers the batch's episodes from there (a shard of a seed's episodes has the same ones as the whole). Episodes
    run the full 300 / 600 / 800 steps (Maze2D never terminates); the score is D4RL's normalized return.
    """

    def __init__(self, env_name: str, episodes: int, seed: int, multi_task: bool = False, first: int = 0) -> None:
        maze, reward_type = parse_env_name(env_name)
        self.maze = maze
        self.env_name = canonical_env_name(env_name)
        self.envs = [Maze2DEnv(maze, reward_type=reward_type, multi_task=multi_task) for _ in range(episodes)]
        resets = [env.reset(seed=episode_seed(seed, i))[0] for i, env in enumerate(self.envs, first)]
        self.observations = np.stack(resets)
        self.starts = self.observations.copy()
        self.targets = np.stack([env.target for env in self.envs])
        self.goals = goal_states(self.targets)
        self.max_steps = self.envs[0].max_episode_steps
        self.running = np.ones(episodes, dtype=bool)
        self.returns = np.zeros(episodes)
        self.reached = np.zeros(episodes, dtype=bool)
        self.paths = [self.observations[:, :2].copy()]
        self.t = 0
        self._planned: tuple[int, np.ndarray, np.ndarray] | None = None
        self._first_plans_cross_walls: list[bool] | None = None

    def follow(self, plans: list[Any], t: int) -> np.ndarray:
        """The open-loop controller's actions towards each episode's plan at step ``t`` of the plan."""
        if self._planned is None or self._planned[0] != id(plans):
            if self._first_plans_cross_walls is None:  # the first decision: the plan each episode follows
                self._first_plans_cross_walls = [plan_crosses_wall(self.maze, p.observations[:, :2]) for p in plans]
            lengths = np.array([p.observations.shape[0] for p in plans])
            planned = np.zeros((len(plans), lengths.max(), self.observations.shape[1]))
            for i, p in enumerate(plans):
                planned[i, : lengths[i]] = p.observations
            self._planned = (id(plans), planned, lengths)
        _, planned, lengths = self._planned
        return maze2d_follow_actions(planned, lengths, t, self.observations)

    def step(self, rows: np.ndarray, actions: np.ndarray) -> None:
        """Step the episodes ``rows`` (every episode: Maze2D runs in full lockstep)."""
        for row, action in zip(rows, actions, strict=True):
            obs, reward, _, _, info = self.envs[row].step(action)
            self.observations[row] = obs
            self.returns[row] += reward
            self.reached[row] |= info["distance"] <= GOAL_RADIUS
        self.paths.append(self.observations[:, :2].copy())
        self.t += 1
        if self.t >= self.max_steps:
            self.running[:] = False

    def results(self) -> dict[str, Any]:
        """Per-episode raw returns, normalized scores, success (within the goal radius at the end), reached (at
        any step), final distances, targets, and whether the first plan crosses a wall
        (:func:`~rediffuser.envs.maze2d.plan_crosses_wall`; with its rate)."""
        final_distance = np.linalg.norm(self.observations[:, :2] - self.targets, axis=1)
        scores = np.asarray(normalized_score(self.env_name, self.returns), dtype=np.float64)
        success = final_distance <= GOAL_RADIUS
        return {
            "normalized_mean": float(scores.mean()),
            "normalized_scores": scores.round(4).tolist(),
            "raw_returns": self.returns.tolist(),
            "success_rate": float(success.mean()),
            "reached_rate": float(self.reached.mean()),
            "success": success.tolist(),
            "final_distance": final_distance.round(6).tolist(),
            "targets": self.targets.round(6).tolist(),
            **self._wall_report(),
        }

    def _wall_report(self) -> dict[str, Any]:
        if self._first_plans_cross_walls is None:
            return {}
        crossing = self._first_plans_cross_walls
        return {"plan_crosses_wall": crossing, "plans_crossing_walls": float(np.mean(crossing))}

    def executed_paths(self) -> np.ndarray:
        """The executed xy paths ``[N, T + 1, 2]``."""
        return np.stack(self.paths, axis=1)
