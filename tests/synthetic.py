"""Small synthetic offline datasets for tests (no simulator needed)."""

from __future__ import annotations

import numpy as np

from rediffuser.data.hdf5 import OfflineDataset


def straight_paths(n_paths: int = 64, length: int = 24, seed: int = 0) -> OfflineDataset:
    """Point-mass paths that go in a straight line at constant speed from a random start to a random end.

    Observations (x, y, vx, vy) in [0, 4]^2, actions = velocity. Each path ends with a timeout.
    """
    rng = np.random.default_rng(seed)
    starts = rng.uniform(0.0, 4.0, size=(n_paths, 2))
    ends = rng.uniform(0.0, 4.0, size=(n_paths, 2))
    fraction = np.linspace(0.0, 1.0, length)[None, :, None]
    positions = starts[:, None] + fraction * (ends - starts)[:, None]
    velocity = np.repeat(((ends - starts) / (length - 1))[:, None], length, axis=1)
    observations = np.concatenate([positions, velocity], axis=-1).reshape(-1, 4).astype(np.float32)
    actions = velocity.reshape(-1, 2).astype(np.float32)
    timeouts = np.zeros(n_paths * length, dtype=bool)
    timeouts[length - 1 :: length] = True
    return OfflineDataset(
        observations=observations,
        actions=actions,
        rewards=np.zeros(n_paths * length, np.float32),
        terminals=np.zeros(n_paths * length, dtype=bool),
        timeouts=timeouts,
    )


def locomotion_like(n_episodes: int = 12, max_length: int = 40, obs_dim: int = 11, act_dim: int = 3, seed: int = 0):
    """Random-walk episodes of varying length; some end by termination, some by time-out; a trailing partial one.

    Hopper-sized by default (11 / 3), so training under the hopper task accepts it.
    """
    rng = np.random.default_rng(seed)
    observations, actions, rewards, terminals, timeouts = [], [], [], [], []
    for episode in range(n_episodes + 1):
        length = int(rng.integers(max_length // 2, max_length + 1))
        obs = np.cumsum(rng.normal(size=(length, obs_dim)), axis=0) * 0.1
        act = np.tanh(rng.normal(size=(length, act_dim)))
        observations.append(obs)
        actions.append(act)
        rewards.append(obs[:, 0] + 1.0)
        term, tout = np.zeros(length, bool), np.zeros(length, bool)
        if episode < n_episodes:  # the last one stays partial
            (term if episode % 2 else tout)[-1] = True
        terminals.append(term)
        timeouts.append(tout)
    return OfflineDataset(
        observations=np.concatenate(observations).astype(np.float32),
        actions=np.concatenate(actions).astype(np.float32),
        rewards=np.concatenate(rewards).astype(np.float32),
        terminals=np.concatenate(terminals),
        timeouts=np.concatenate(timeouts),
    )


class SyntheticEpisodes:
    """An episode batch for any registered task, without a simulator (the rollout harness's test double).

    ``env_name`` is the task's name. A step moves the state by 0.05 x the action (padded or cut to the state size);
    a task without actions (KUKA: plans are states) sets the state to the action, as position control would. The
    reward is ``-|state[:2]|``; episodes last ``max_steps`` steps; goal-conditioned tasks get random goals.
    """

    def __init__(self, env_name: str, episodes: int, seed: int, multi_task: bool = False, first: int = 0) -> None:
        from rediffuser.tasks import get_task

        self.task = get_task(env_name)
        self.max_steps = 45 if self.task.control.kind == "stages" else 5  # stages: 3 plans of 16 states
        self.env_name = f"synthetic-{env_name}"
        dim = self.task.observation_dim
        rngs = [np.random.default_rng([seed, k]) for k in range(first, first + episodes)]  # episode k's own draws
        self.observations = np.stack([rng.uniform(0.0, 1.0, dim) for rng in rngs])
        goals = np.stack([rng.uniform(0.0, 1.0, dim) for rng in rngs])
        self.goals = goals if self.task.goal_conditioned else None
        self.running = np.ones(episodes, dtype=bool)
        self.returns = np.zeros(episodes)
        self.steps = np.zeros(episodes, dtype=int)

    def follow(self, plans, t: int) -> np.ndarray:
        """Position control for state-only plans (KUKA), the planned actions otherwise."""
        if self.task.action_dim == 0:
            return np.stack([p.observations[min(t + 1, len(p.observations) - 1)] for p in plans])
        return np.stack([p.actions[min(t, len(p.actions) - 1)] for p in plans])

    def step(self, rows: np.ndarray, actions: np.ndarray) -> None:
        dim = self.observations.shape[1]
        for row, action in zip(rows, np.asarray(actions, dtype=np.float64), strict=True):
            if self.task.action_dim == 0:
                self.observations[row] = action
            else:
                move = np.zeros(dim)
                move[: min(dim, len(action))] = action[:dim]
                self.observations[row] += 0.05 * move
            self.returns[row] -= float(np.linalg.norm(self.observations[row, :2]))
            self.steps[row] += 1
            if self.steps[row] >= self.max_steps:
                self.running[row] = False

    def results(self) -> dict:
        return {
            "raw_returns": self.returns.tolist(),
            "normalized_scores": (100.0 + self.returns).tolist(),
            "success_rate": float(np.mean(self.steps >= self.max_steps)),
        }
