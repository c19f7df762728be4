"""Window datasets: fixed-horizon slices of episodes, normalized, in the ``[action, observation]`` row layout.

Four kinds (the first three as the reference Diffuser uses them):

* ``padded`` (locomotion): windows start at ``0 .. min(L - 1, max_path_length - H) - 1`` of an episode of length
  L (the reference's rule), so short (terminated) episodes give windows that run past their end, filled with
  raw zeros (the reference's padding) normalized like real rows. Conditioned on the first state.
* ``goal`` (Maze2D): windows lie fully inside a path (no padding) and are conditioned on their first and last
  state, which is how the planner is later asked to go from the current state to the target.
* ``ends`` (KUKA): every window inside a demonstration (no padding), conditioned on its first state, its last
  state or both, a third each, drawn per window when a batch is sampled (the reference's training; at test time
  plans are conditioned on the first state only). An unconditioned end is a row of NaN in the conditions.
* ``first`` (the KUKA quick preset): every window inside a demonstration, conditioned on its first state only, as
  every plan is at test time.
* ``max_start`` (any kind): windows start only within the first ``max_start + 1`` rows of an episode (the KUKA
  quick preset: every plan at test time starts at home, where a demonstration starts).
* ``min_episode_length`` (any kind): episodes (pieces) shorter than this give no windows; the normalizer is still
  fitted on every real step, so that models trained with and without it share one normalizer (a Diffuser trained
  without the short, falling episodes of a replay dataset plans with the value model of all windows).
* value targets (for either kind, ``with_values=True``): the discounted return from the window's first step to
  the end of its episode, ``V_t = sum_k gamma^k r_{t+k}``, with ``termination_penalty`` added to the last reward of
  episodes that end by termination (not by time-out).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch

from rediffuser.data.episodes import episode_bounds, split_lengths
from rediffuser.data.hdf5 import OfflineDataset
from rediffuser.data.normalizers import Normalizer, fit_normalizer
from rediffuser.errors import ConfigError, DatasetError

WindowKind = Literal["padded", "goal", "ends", "first"]
WINDOW_KINDS: tuple[str, ...] = ("padded", "goal", "ends", "first")
Conditions = dict[int, torch.Tensor]


@dataclass
class Batch:
    """A training batch: normalized trajectories ``[B, H, A + O]``, their conditions and optional values; under
    data parallelism the rank's slice of the global batch, with the slice named in ``shard``."""

    trajectories: torch.Tensor
    conditions: Conditions
    values: torch.Tensor | None = None
    shard: tuple[int, int] = (0, 1)  # (rank, world size): this batch is that slice of a global batch

    def to(self, device: torch.device | str) -> Batch:
        return Batch(
            trajectories=self.trajectories.to(device),
            conditions={k: v.to(device) for k, v in self.conditions.items()},
            values=None if self.values is None else self.values.to(device),
            shard=self.shard,
        )


def discounted_returns(rewards: np.ndarray, bounds: np.ndarray, discount: float) -> np.ndarray:
    """Per step, the discounted sum of rewards from that step to the end of its episode."""
    returns = np.zeros(len(rewards), dtype=np.float64)
    for start, end in bounds:
        running = 0.0
        for t in range(int(end) - 1, int(start) - 1, -1):
            running = float(rewards[t]) + discount * running
            returns[t] = running
    return returns


class WindowDataset:
    """Normalized windows of ``horizon`` steps cut from the episodes of an :class:`OfflineDataset`.

    Args:
        data: the transitions.
        horizon: window length H.
        kind: ``"padded"``, ``"goal"``, ``"ends"`` or ``"first"`` (see the module docstring).
        normalizer: ``"gaussian"`` or ``"limits"``, fitted on the real steps of complete episodes only.
        max_path_length: episodes longer than this are cut into consecutive pieces.
        max_start: windows start at rows ``0 .. max_start`` of an episode (piece) only; None: at every start.
        min_episode_length: episodes (pieces) shorter than this give no windows (1: every episode).
        timeouts: optional replacement for the stored timeouts (e.g. Maze2D's leave-goal re-segmentation).
        with_values: also compute value targets (discount, termination_penalty).
    """

    def __init__(
        self,
        data: OfflineDataset,
        horizon: int,
        kind: WindowKind = "padded",
        normalizer: str = "gaussian",
        max_path_length: int = 1000,
        max_start: int | None = None,
        min_episode_length: int = 1,
        timeouts: np.ndarray | None = None,
        with_values: bool = False,
        discount: float = 0.997,
        termination_penalty: float = -100.0,
    ) -> None:
        if horizon < 1:
            raise ConfigError(f"horizon must be at least 1, got {horizon}")
        if kind not in WINDOW_KINDS:
            raise ConfigError(f"unknown window kind '{kind}'; choose one of {', '.join(WINDOW_KINDS)}")
        self.horizon = horizon
        self.kind = kind
        if max_start is not None and max_start < 0:
            raise ConfigError(f"max_start must be at least 0 (or None for every start), got {max_start}")
        if min_episode_length < 1:
            raise ConfigError(f"min_episode_length must be at least 1, got {min_episode_length}")
        self.max_path_length = max_path_length
        self.max_start = max_start
        self.min_episode_length = min_episode_length
        self.action_dim = data.action_dim
        self.observation_dim = data.observation_dim
        stored_timeouts = data.timeouts if timeouts is None else np.asarray(timeouts, dtype=bool)
        bounds = split_lengths(episode_bounds(data.terminals, stored_timeouts), max_path_length)
        self.bounds = bounds
        real = np.concatenate([np.arange(s, e) for s, e in bounds])
        raw_rows = np.concatenate([data.actions, data.observations], axis=1)
        self.normalizer: Normalizer = fit_normalizer(normalizer, raw_rows[real])
        self.rows = np.asarray(self.normalizer.normalize(raw_rows.astype(np.float32)), dtype=np.float32)
        self.pad_row = np.asarray(self.normalizer.normalize(np.zeros((1, raw_rows.shape[1]), np.float32)))[0]
        self.starts, self.ends = self._window_starts(bounds)
        if self.starts.size == 0:
            longest = int((bounds[:, 1] - bounds[:, 0]).max())
            if longest < min_episode_length:
                raise DatasetError(
                    f"no episode has min_episode_length {min_episode_length} steps (longest has {longest}); "
                    "lower data.min_episode_length"
                )
            raise DatasetError(
                f"no episode is long enough for horizon {horizon} (longest has {longest} steps); "
                "use a shorter horizon or padded windows"
            )
        self.values: np.ndarray | None = None
        if with_values:
            rewards = data.rewards.astype(np.float64).copy()
            ends_by_termination = bounds[data.terminals[bounds[:, 1] - 1], 1] - 1
            rewards[ends_by_termination] += termination_penalty
            self.values = discounted_returns(rewards, bounds, discount)[self.starts].astype(np.float32)

    def _window_starts(self, bounds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        starts, ends = [], []
        for start, end in bounds:
            if end - start < self.min_episode_length:
                continue
            if self.kind == "padded":  # the reference: starts below min(L - 1, max_path_length - H)
                count = min(end - start - 1, self.max_path_length - self.horizon)
            else:  # every window that lies inside the path
                count = end - start - self.horizon + 1
            if self.max_start is not None:
                count = min(count, self.max_start + 1)
            if count < 1:
                continue
            window_starts = np.arange(start, start + count)
            starts.append(window_starts)
            ends.append(np.full_like(window_starts, end))
        if not starts:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        return np.concatenate(starts), np.concatenate(ends)

    def __len__(self) -> int:
        return int(self.starts.size)

    @property
    def transition_dim(self) -> int:
        return self.action_dim + self.observation_dim

    def windows(self, indices: np.ndarray, rng: np.random.Generator | None = None) -> Batch:
        """The windows with the given indices (in ``[0, len(self))``) as a batch (``ends`` windows draw which
        ends condition them from ``rng``; without one, both ends do)."""
        offsets = np.arange(self.horizon)
        rows_index = self.starts[indices, None] + offsets[None, :]
        valid = rows_index < self.ends[indices, None]
        trajectories = self.rows[np.minimum(rows_index, self.ends[indices, None] - 1)]
        trajectories[~valid] = self.pad_row
        observations = trajectories[:, :, self.action_dim :]
        conditions = {0: torch.from_numpy(observations[:, 0].copy())}
        if self.kind in ("goal", "ends"):
            conditions[self.horizon - 1] = torch.from_numpy(observations[:, -1].copy())
        if self.kind == "ends" and rng is not None:  # 0: first only, 1: last only, 2: both
            which = rng.integers(0, 3, size=len(indices))
            conditions[0][torch.from_numpy(which == 1)] = float("nan")
            conditions[self.horizon - 1][torch.from_numpy(which == 0)] = float("nan")
        values = None
        if self.values is not None:
            values = torch.from_numpy(self.values[indices, None].copy())
        return Batch(torch.from_numpy(trajectories), conditions, values)

    def sample(self, batch_size: int, rng: np.random.Generator) -> Batch:
        """A batch of windows drawn uniformly (with replacement) using ``rng``."""
        return self.windows(rng.integers(0, len(self), size=batch_size), rng)
