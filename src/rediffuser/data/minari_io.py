"""Minari datasets (Farama's successor of D4RL): load a dataset already on the user's disk into the D4RL layout,
and export ours to Minari's format. Needs the optional ``minari`` package (``pip install 'rediffuser[minari]'``);
nothing is downloaded.

Names: ``minari:<dataset id>``, e.g. ``minari:mujoco/hopper/medium-v0``, looked up in ``$MINARI_DATASETS_PATH``
(default ``~/.minari/datasets``). Minari stores episodes with ``T + 1`` observations (the last one after the final
action) and per-step ``terminations`` / ``truncations``; the D4RL layout keeps the first ``T`` observations,
``next_observations``, ``terminals`` and ``timeouts``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from rediffuser.data.episodes import episode_bounds
from rediffuser.data.hdf5 import OfflineDataset
from rediffuser.errors import ConfigError, DatasetError

PREFIX = "minari:"


def minari_id(name: str) -> str | None:
    """The Minari dataset id of ``minari:<id>``; None for any other name."""
    name = str(name).strip()
    return name[len(PREFIX) :] if name.startswith(PREFIX) else None


def _minari() -> Any:
    try:
        import minari
    except ImportError:
        raise ConfigError("Minari datasets need the minari package: pip install 'rediffuser[minari]'") from None
    return minari


def load_minari(dataset_id: str) -> OfflineDataset:
    """A local Minari dataset as an :class:`OfflineDataset` (every episode, in order; never downloads)."""
    minari = _minari()
    try:
        dataset = minari.load_dataset(dataset_id, download=False)
    except (FileNotFoundError, ValueError, KeyError) as error:
        raise DatasetError(
            f"Minari dataset '{dataset_id}' is not on this machine ({str(error).splitlines()[0]}); put it under "
            "$MINARI_DATASETS_PATH or ~/.minari/datasets (rediffuser never downloads)"
        ) from None
    parts: dict[str, list[np.ndarray]] = {k: [] for k in ("obs", "next", "act", "rew", "term", "trunc")}
    for episode in dataset.iterate_episodes():
        observations = np.asarray(episode.observations, dtype=np.float32)
        steps = len(episode.actions)
        if observations.ndim != 2 or len(observations) != steps + 1:
            raise DatasetError(
                f"Minari dataset '{dataset_id}' episode {episode.id}: {len(observations)} observations for {steps} "
                "actions (expected one more); only flat Box observations are supported"
            )
        parts["obs"].append(observations[:-1])
        parts["next"].append(observations[1:])
        parts["act"].append(np.asarray(episode.actions, dtype=np.float32).reshape(steps, -1))
        parts["rew"].append(np.asarray(episode.rewards, dtype=np.float32))
        parts["term"].append(np.asarray(episode.terminations, dtype=bool))
        parts["trunc"].append(np.asarray(episode.truncations, dtype=bool) & ~parts["term"][-1])
    if not parts["obs"]:
        raise DatasetError(f"Minari dataset '{dataset_id}' holds no episodes")
    return OfflineDataset(
        observations=np.concatenate(parts["obs"]),
        actions=np.concatenate(parts["act"]),
        rewards=np.concatenate(parts["rew"]),
        terminals=np.concatenate(parts["term"]),
        timeouts=np.concatenate(parts["trunc"]),
        next_observations=np.concatenate(parts["next"]),
        attrs={"source": f"{PREFIX}{dataset_id}", "total_episodes": int(dataset.total_episodes)},
    )


def export_minari(data: OfflineDataset, dataset_id: str, env_id: str | None = None, description: str = "") -> str:
    """Write ``data``'s complete episodes as the local Minari dataset ``dataset_id``; returns the id.

    An episode's final observation is its last ``next_observation`` (or a repeat of its last observation when the
    file has none). The trailing partial episode, which has no end flag, is left out, as D4RL loaders do.
    """
    minari = _minari()
    from gymnasium import spaces
    from minari.data_collector import EpisodeBuffer

    if dataset_id in minari.list_local_datasets():
        raise ConfigError(f"a Minari dataset '{dataset_id}' exists already; choose another id or delete it first")
    buffers = []
    for begin, end in episode_bounds(data.terminals, data.timeouts):
        observations = data.observations[begin:end]
        last = data.next_observations[end - 1] if data.next_observations is not None else observations[-1]
        buffers.append(
            EpisodeBuffer(
                observations=np.concatenate([observations, last[None]]).astype(np.float32),
                actions=data.actions[begin:end].astype(np.float32),
                rewards=data.rewards[begin:end].astype(np.float64).tolist(),
                terminations=data.terminals[begin:end].tolist(),
                truncations=data.timeouts[begin:end].tolist(),
            )
        )
    import warnings

    box = lambda dim, bound: spaces.Box(-bound, bound, shape=(dim,), dtype=np.float32)  # noqa: E731
    with warnings.catch_warnings():  # Minari asks for an author e-mail and an evaluation env: not ours to give
        warnings.simplefilter("ignore")  # and gymnasium's note that v4 ids are old (we use them on purpose)
        _create(minari, dataset_id, buffers, env_id, box(data.observation_dim, np.inf), box(data.action_dim, 1.0),
                description)  # fmt: skip
    return dataset_id


def _create(minari: Any, dataset_id: str, buffers: list, env_id: str | None, observation_space, action_space,
            description: str) -> None:  # fmt: skip
    minari.create_dataset_from_buffers(
        dataset_id,
        buffers,
        env=env_id,
        algorithm_name="rediffuser",
        author="rediffuser",
        observation_space=observation_space,
        action_space=action_space,
        description=description or "exported by rediffuser from a D4RL-layout dataset",
        data_format="hdf5",
    )
