"""MuJoCo locomotion environments (hopper, walker2d, halfcheetah) and D4RL's normalized score.

We use Gymnasium's ``*-v4`` ids on the official ``mujoco`` bindings: they keep the models, rewards, termination
and observations of the gym ``*-v2`` environments that D4RL's datasets were collected on (``Hopper-v5`` pays the
alive bonus only when healthy, ``Walker2d-v5`` changes a foot's friction). No MuJoCo release promises identical
numbers across versions, so scores measured here are "D4RL-normalized on Gymnasium v4", not D4RL's own numbers.
"""

from __future__ import annotations

import contextlib
import sys
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from rediffuser.errors import ConfigError
from rediffuser.tasks.locomotion import ENVIRONMENTS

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


# The facts live in the task registry (rediffuser.tasks.locomotion); the environment reads them from there.
LOCOMOTION_ENVS: dict[str, LocomotionSpec] = {
    name: LocomotionSpec(name, env_id, obs, act, random, expert)
    for name, (env_id, obs, act, random, expert, _) in ENVIRONMENTS.items()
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


# MuJoCo's notices about Gymnasium's own model files, printed from C at every ``make`` (dozens per halfcheetah seed):
# harmless, and not ours to fix (half_cheetah.xml sets ``settotalmass``)
KNOWN_MODEL_NOTICES = ("compiler attribute 'settotalmass' is deprecated",)


@contextlib.contextmanager
def known_model_notices_dropped() -> Iterator[None]:
    """Drop MuJoCo's :data:`KNOWN_MODEL_NOTICES` while models compile; every other MuJoCo warning goes to the handler
    that was installed before (without one, to standard error: MuJoCo's own default also appends to
    ``MUJOCO_LOG.TXT``). MuJoCo's hook is global to the process: environments are made one at a time here (episode
    batches in a loop, KUKA's workers in processes of their own), which this relies on."""
    import mujoco

    previous = mujoco.get_mju_user_warning()

    def handler(message: str) -> None:
        if any(notice in message for notice in KNOWN_MODEL_NOTICES):
            return
        if previous is not None:
            previous(message)
        else:
            print(f"WARNING: {message}", file=sys.stderr)

    mujoco.set_mju_user_warning(handler)
    try:
        yield
    finally:
        mujoco.set_mju_user_warning(previous)


def make_locomotion_env(name: str, **kwargs) -> gym.Env:
    """``gymnasium.make`` of the ``*-v4`` id, with its 1000-step time limit (Python deprecation notices and
    :data:`KNOWN_MODEL_NOTICES` silenced)."""
    spec = locomotion_spec(name)
    with warnings.catch_warnings(), known_model_notices_dropped():
        warnings.simplefilter("ignore")
        return gym.make(spec.env_id, max_episode_steps=MAX_EPISODE_STEPS, **kwargs)


def forward_position(env: gym.Env) -> float:
    """The torso's x position (forward progress), read from the simulator."""
    return float(env.unwrapped.data.qpos[0])


class LocomotionEpisodes:
    """``episodes`` locomotion episodes stepped in lockstep (an episode batch of the rollout harness).

    Episode ``k`` of evaluation seed ``seed`` resets with seed ``1000 * seed + k`` (or ``reset_seed + k``). An
    episode ends when the robot falls (terminated) or after ``max_steps`` steps.
    """

    def __init__(
        self,
        env_name: str,
        episodes: int,
        seed: int = 0,
        multi_task: bool = False,
        reset_seed: int | None = None,
        max_steps: int = MAX_EPISODE_STEPS,
        first: int = 0,
    ) -> None:
        if episodes < 1:
            raise ConfigError(f"episodes must be at least 1, got {episodes}")
        if multi_task:
            raise ConfigError("--multi-task is a Maze2D setting; locomotion has no goals")
        self.spec = locomotion_spec(env_name)
        self.env_name = self.spec.env_id
        base = 1000 * seed if reset_seed is None else reset_seed
        self.envs = [make_locomotion_env(self.spec.name, disable_env_checker=True) for _ in range(episodes)]
        self.observations = np.stack([env.reset(seed=base + k)[0] for k, env in enumerate(self.envs, first)])
        self.goals = None
        self.max_steps = max_steps
        self.start_x = np.array([forward_position(env) for env in self.envs])
        self.end_x = self.start_x.copy()
        self.returns, self.lengths = np.zeros(episodes), np.zeros(episodes, dtype=np.int64)
        self.running, self.fell = np.ones(episodes, dtype=bool), np.zeros(episodes, dtype=bool)
        self.first_states = [self.observations[0].copy()]  # episode 0's visited states (Figure 5)

    def step(self, rows: np.ndarray, actions: np.ndarray) -> None:
        for row, k in enumerate(rows):
            observation, reward, terminated, truncated, _ = self.envs[k].step(actions[row])
            self.observations[k] = observation
            self.returns[k] += reward
            self.lengths[k] += 1
            if terminated or truncated or self.lengths[k] >= self.max_steps:
                self.running[k], self.fell[k] = False, bool(terminated)
                self.end_x[k] = forward_position(self.envs[k])
            if k == 0:
                self.first_states.append(observation.copy())

    @property
    def forward_speed(self) -> np.ndarray:
        """Mean forward speed of each episode (m/s)."""
        return (self.end_x - self.start_x) / (np.maximum(self.lengths, 1) * self.envs[0].unwrapped.dt)

    def results(self) -> dict[str, object]:
        """Raw returns, D4RL-normalized scores, lengths, falls, mean forward speed; success = no fall in 1000 steps."""
        return {
            "raw_returns": self.returns.round(4).tolist(),
            "normalized_scores": np.asarray(normalized_score(self.spec.name, self.returns)).round(4).tolist(),
            "lengths": self.lengths.tolist(),
            "falls": int(self.fell.sum()),
            "fell": self.fell.tolist(),
            "forward_speed": float(self.forward_speed.mean()),
            "success_rate": float(np.mean(~self.fell & (self.lengths >= self.max_steps))),
        }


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

    batch = LocomotionEpisodes(name, episodes, reset_seed=seed, max_steps=max_steps)
    decisions, policy_seconds = 0, 0.0
    while batch.running.any():
        active = np.flatnonzero(batch.running)
        began = time.perf_counter()
        actions = np.asarray(act(batch.observations[active]))
        policy_seconds += time.perf_counter() - began
        decisions += len(active)
        batch.step(active, actions)
    return Rollouts(batch.returns, batch.lengths, batch.fell, batch.forward_speed, decisions, policy_seconds)
