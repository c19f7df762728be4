"""MuJoCo locomotion environments (hopper, walker2d, halfcheetah) and D4RL's normalized score.

We use Gymnasium's ``*-v4`` ids on the official ``mujoco`` bindings: they keep the models, rewards, termination
and observations of the gym ``*-v2`` environments that D4RL's datasets were collected on (``Hopper-v5`` pays the
alive bonus only when healthy, ``Walker2d-v5`` changes a foot's friction). No MuJoCo release promises identical
numbers across versions, so scores measured here are "D4RL-normalized on Gymnasium v4", not D4RL's own numbers.
"""

from __future__ import annotations

import warnings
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
