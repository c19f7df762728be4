"""MuJoCo locomotion environments (hopper, walker2d, halfcheetah) and D4RL's normalized score.

We use Gymnasium's ``*-v4`` ids on the official ``mujoco`` bindings: they keep the models, rewards, termination
and observations of the gym ``*-v2`` environments that D4RL's datasets were collected on (``Hopper-v5`` pays the
alive bonus only when healthy, ``Walker2d-v5`` changes a foot's friction). No MuJoCo release promises identical
numbers across versions, so scores measured here are "D4RL-normalized on Gymnasium v4", not D4RL's own numbers.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from rediffuser.errors import ConfigError

MAX_EPISODE_STEPS = 1000


@dataclass(frozen=True)
class LocomotionSpec:
    """One locomotion environment: its Gymnasium id, sizes and D4RL's score anchors."""

    name: str
    env_id: str
    observation_dim: int
    action_dim: int
    random_score: float
    expert_score: float


LOCOMOTION_ENVS: dict[str, LocomotionSpec] = {
    "hopper": LocomotionSpec("hopper", "Hopper-v4", 11, 3, -20.272305, 3234.3),
    "walker2d": LocomotionSpec("walker2d", "Walker2d-v4", 17, 6, 1.629008, 4592.3),
    "halfcheetah": LocomotionSpec("halfcheetah", "HalfCheetah-v4", 17, 6, -280.178953, 12135.0),
}


def locomotion_spec(name: str) -> LocomotionSpec:
    """The spec for ``hopper`` / ``Hopper-v4`` / ``hopper-medium-v2`` (any D4RL-style name of the family)."""
    key = name.strip().lower().split("-", 1)[0].replace("_", "")
    if key in LOCOMOTION_ENVS:
        return LOCOMOTION_ENVS[key]
    raise ConfigError(f"unknown locomotion environment '{name}'; choose one of {', '.join(LOCOMOTION_ENVS)}")


def normalized_score(name: str, episode_return: float | np.ndarray) -> float | np.ndarray:
    """D4RL's normalized score, 100 * (R - random) / (expert - random)."""
    spec = locomotion_spec(name)
    return 100.0 * (np.asarray(episode_return) - spec.random_score) / (spec.expert_score - spec.random_score)


def make_locomotion_env(name: str, **kwargs) -> gym.Env:
    """``gymnasium.make`` of the ``*-v4`` id, with its 1000-step time limit (deprecation notices silenced)."""
    spec = locomotion_spec(name)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return gym.make(spec.env_id, max_episode_steps=MAX_EPISODE_STEPS, **kwargs)


def forward_position(env: gym.Env) -> float:
    """The torso's x position (forward progress), read from the simulator."""
    return float(env.unwrapped.data.qpos[0])


@dataclass
class Rollouts:
    """Episodes of one lockstep rollout: returns, lengths, falls and mean forward speed per episode."""

    returns: np.ndarray
    lengths: np.ndarray
    fell: np.ndarray
    forward_speed: np.ndarray
    decisions: int
    seconds_in_policy: float


def rollout_policy(
    act: Callable[[np.ndarray], np.ndarray], name: str, episodes: int, seed: int, max_steps: int = MAX_EPISODE_STEPS
) -> Rollouts:
    """Run ``episodes`` episodes in lockstep, one batched ``act(observations [n, obs]) -> actions [n, act]`` call
    per step for the episodes still running; episode ``k`` resets with seed ``seed + k``."""
    import time

    if episodes < 1:
        raise ConfigError(f"episodes must be at least 1, got {episodes}")
    envs = [make_locomotion_env(name, disable_env_checker=True) for _ in range(episodes)]
    observations = np.stack([env.reset(seed=seed + k)[0] for k, env in enumerate(envs)])
    start_x = np.array([forward_position(env) for env in envs])
    end_x = start_x.copy()
    returns, lengths = np.zeros(episodes), np.zeros(episodes, dtype=np.int64)
    running, fell = np.ones(episodes, dtype=bool), np.zeros(episodes, dtype=bool)
    decisions, policy_seconds = 0, 0.0
    while running.any():
        active = np.flatnonzero(running)
        began = time.perf_counter()
        actions = np.asarray(act(observations[active]))
        policy_seconds += time.perf_counter() - began
        decisions += len(active)
        for row, k in enumerate(active):
            observation, reward, terminated, truncated, _ = envs[k].step(actions[row])
            observations[k] = observation
            returns[k] += reward
            lengths[k] += 1
            if terminated or truncated or lengths[k] >= max_steps:
                running[k], fell[k] = False, bool(terminated)
                end_x[k] = forward_position(envs[k])
    speed = (end_x - start_x) / (lengths * envs[0].unwrapped.dt)
    return Rollouts(returns, lengths, fell, speed, decisions, policy_seconds)
