"""Local generation of D4RL's ``maze2d-*-v1`` datasets (spec: The dataset recipe).

The recipe, as D4RL's generator ran it, minus its duplicated-observation bug:

* one continuous trajectory: draw a random target (multi-task style), reset the ball once;
* every step: the waypoint expert's action (:class:`~rediffuser.envs.waypoint_expert.WaypointExpert`) plus
  ``N(0, 0.5^2)`` noise, clipped to ``[-1, 1]`` (the v1 data are D4RL's "noisy" runs);
* when the expert reports done, or after 300 / 600 / 800 steps since the last switch, a new random target is
  drawn and the ball is *not* reset; that step's ``timeouts`` flag is True;
* rewards are relabelled afterwards against the fixed G goal on each step's own observation (sparse, 0.5);
* D4RL recorded the pre-switch observation twice after every goal switch (it kept the old state instead of the
  stepped one); here every observation is the state the action was taken in, so
  ``observations[t + 1]`` is always the physics successor of ``(observations[t], actions[t])``.

Arrays are float32 (``observations``, ``actions``, ``rewards``, ``infos/goal``, ``infos/qpos``, ``infos/qvel``)
and booleans (``terminals`` all False, ``timeouts``). Default sizes 1M / 2M / 4M transitions. The physics is
stepped directly on the ``MjModel`` in a tight loop of plain floats: tens of thousands of steps per second on
one core (``benchmarks/maze2d_generation_speed.py``).
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
from tqdm.auto import tqdm

import rediffuser
from rediffuser.data.hdf5 import OfflineDataset, save_d4rl
from rediffuser.envs.maze2d import (
    GOAL_RADIUS,
    MAX_EPISODE_STEPS,
    build_model,
    canonical_env_name,
    free_cells,
    goal_xy,
    parse_env_name,
    physics_step,
    sample_reset_state,
    sample_target,
    set_physics_state,
)
from rediffuser.envs.waypoint_expert import WaypointExpert
from rediffuser.errors import ConfigError

GENERATOR_VERSION = "1"
GENERATOR_NAME = "rediffuser.data.maze2d_generator"
COMPLETE_ATTR = "complete"
DEFAULT_SIZES: dict[str, int] = {"umaze": 1_000_000, "medium": 2_000_000, "large": 4_000_000}
ACTION_NOISE_STD = 0.5
_NOISE_CHUNK = 1 << 16
_PROGRESS_EVERY = 10_000


@dataclass(frozen=True)
class GenerationStats:
    """Timing of one generation run."""

    steps: int
    seconds: float

    @property
    def steps_per_second(self) -> float:
        return self.steps / self.seconds if self.seconds > 0 else float("inf")


def default_size(env_name: str) -> int:
    """D4RL's dataset size for the maze of ``env_name``: 1M (umaze), 2M (medium), 4M (large)."""
    return DEFAULT_SIZES[parse_env_name(env_name)[0]]


def check_size(size: int) -> int:
    """Return ``size`` if it is a positive integer, else raise :class:`ConfigError`."""
    if isinstance(size, bool) or not isinstance(size, int | np.integer) or size <= 0:
        raise ConfigError(f"dataset size must be a positive number of transitions, got {size!r}; e.g. --size 100000")
    return int(size)


def relabel_rewards(observations: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Sparse rewards against the fixed goal on each observation: ``1`` within 0.5 (inclusive), else ``0``."""
    distance = np.hypot(observations[:, 0] - goal[0], observations[:, 1] - goal[1])
    return (distance <= GOAL_RADIUS).astype(np.float32)


def _rollout(maze: str, size: int, seed: int, progress: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Run the recipe's single trajectory; return observations (N, 4), actions (N, 2), goals (N, 2) as float32
    and the goal-switch flags (N,)."""
    env_rng, expert_rng, noise_rng = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(3))
    model = build_model(maze)
    data = mujoco.MjData(model)
    cells = free_cells(maze)
    expert = WaypointExpert(maze, expert_rng)
    max_steps = MAX_EPISODE_STEPS[maze]

    observations = np.empty(size * 4, dtype=np.float32)
    actions = np.empty(size * 2, dtype=np.float32)
    goals = np.empty(size * 2, dtype=np.float32)
    switches = np.zeros(size, dtype=bool)
    obs_out, act_out, goal_out = memoryview(observations), memoryview(actions), memoryview(goals)

    tx, ty = sample_target(env_rng, cells).tolist()
    set_physics_state(model, data, *sample_reset_state(env_rng, cells))
    qpos, qvel = data.qpos, data.qvel
    act = expert.act_xy
    noise: list[float] = []
    k = len(noise)
    since_switch = 0
    bar = tqdm(total=size, unit="step", unit_scale=True, disable=not progress, desc=f"maze2d-{maze}", leave=False)
    for t in range(size):
        x, y = qpos.tolist()
        vx, vy = qvel.tolist()
        ax, ay, done = act(x, y, vx, vy, tx, ty)
        if k >= len(noise):
            noise = (noise_rng.standard_normal(_NOISE_CHUNK * 2) * ACTION_NOISE_STD).tolist()
            k = 0
        ax = min(max(ax + noise[k], -1.0), 1.0)
        ay = min(max(ay + noise[k + 1], -1.0), 1.0)
        k += 2
        done = done or since_switch >= max_steps
        i = 4 * t
        obs_out[i], obs_out[i + 1], obs_out[i + 2], obs_out[i + 3] = x, y, vx, vy
        act_out[2 * t], act_out[2 * t + 1] = ax, ay
        goal_out[2 * t], goal_out[2 * t + 1] = tx, ty
        physics_step(model, data, ax, ay)
        since_switch += 1
        if done:
            switches[t] = True
            tx, ty = sample_target(env_rng, cells).tolist()
            since_switch = 0
        if progress and (t + 1) % _PROGRESS_EVERY == 0:
            bar.update(_PROGRESS_EVERY)
    bar.update(size - bar.n)
    bar.close()
    if not (math.isfinite(float(observations.min())) and math.isfinite(float(observations.max()))):
        raise RuntimeError("the simulation diverged (non-finite state); please report this with the seed")
    return observations.reshape(size, 4), actions.reshape(size, 2), goals.reshape(size, 2), switches


def generate_maze2d(
    env_name: str, size: int | None = None, seed: int = 0, progress: bool = True
) -> tuple[OfflineDataset, GenerationStats]:
    """Generate a Maze2D dataset by the recipe; return it (not yet written) with its timing.

    Args:
        env_name: ``maze2d-umaze-v1`` / ``maze2d-medium-v1`` / ``maze2d-large-v1`` (``-v1`` optional).
        size: number of transitions; default D4RL's 1M / 2M / 4M.
        seed: seeds everything (reset, targets, waypoint noise, action noise) through one ``SeedSequence``.
        progress: show a tqdm progress bar on stderr.
    """
    name = canonical_env_name(env_name)
    maze, reward_type = parse_env_name(name)
    if reward_type != "sparse":
        raise ConfigError(f"datasets exist for the sparse environments only; use maze2d-{maze}-v1 (got {env_name})")
    size = check_size(default_size(name) if size is None else size)
    start = time.perf_counter()
    observations, actions, goals, switches = _rollout(maze, size, int(seed), progress)
    stats = GenerationStats(steps=size, seconds=time.perf_counter() - start)
    dataset = OfflineDataset(
        observations=observations,
        actions=actions,
        rewards=relabel_rewards(observations, goal_xy(maze)),
        terminals=np.zeros(size, dtype=bool),
        timeouts=switches,
        infos={
            "goal": goals,
            "qpos": np.ascontiguousarray(observations[:, :2]),
            "qvel": np.ascontiguousarray(observations[:, 2:]),
        },
        attrs={
            "env_name": name,
            "maze": maze,
            "size": size,
            "seed": int(seed),
            "generator": GENERATOR_NAME,
            "generator_version": GENERATOR_VERSION,
            "rediffuser_version": rediffuser.__version__,
            "action_noise_std": ACTION_NOISE_STD,
            "max_steps_per_goal": MAX_EPISODE_STEPS[maze],
            COMPLETE_ATTR: True,
        },
    )
    return dataset, stats


def write_maze2d(
    path: str | os.PathLike[str],
    env_name: str,
    size: int | None = None,
    seed: int = 0,
    progress: bool = True,
) -> tuple[Path, GenerationStats]:
    """Generate a Maze2D dataset and write it atomically (gzip HDF5, D4RL layout) to ``path``."""
    dataset, stats = generate_maze2d(env_name, size=size, seed=seed, progress=progress)
    return save_d4rl(path, dataset), stats
