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
