"""Random streams of evaluation: one generator per episode, so that what an episode draws does not depend on which
other episodes share its planner calls (the batch size, the number of data-parallel ranks).

Episode ``k`` of evaluation seed ``s`` draws from a ``torch.Generator`` seeded with :func:`stream_seed`. A planner
call for some episodes receives a :class:`StreamView` of theirs wherever a ``torch.Generator`` is accepted; every
random draw of the sampling code goes through :func:`normal` or :func:`uniform`, which split the leading
dimension of a draw into equal, episode-major blocks (``[episode 0's rows, episode 1's rows, ...]``, as
``repeat_interleave`` lays candidates out) and fill each block from its episode's generator. A plain
``torch.Generator`` passes through unchanged (training, decision collection, direct calls).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from rediffuser.errors import ConfigError


def stream_seed(seed: int, episode: int) -> int:
    """The seed of episode ``episode``'s stream under evaluation seed ``seed`` (NumPy's SeedSequence mixing)."""
    return int(np.random.SeedSequence([int(seed), int(episode)]).generate_state(1, np.uint64)[0] >> 1)


class StreamView:
    """The streams of the episodes of one planner call, in row order (episode-major draws)."""

    def __init__(self, generators: Sequence[torch.Generator]) -> None:
        if not generators:
            raise ConfigError("a planner call needs at least one episode's random stream")
        self.generators = list(generators)

    @property
    def device(self) -> torch.device:
        return self.generators[0].device

    def __len__(self) -> int:
        return len(self.generators)

    def subset(self, rows: Sequence[int] | np.ndarray) -> StreamView:
        """The streams of the episodes at positions ``rows`` of this call."""
        return StreamView([self.generators[int(row)] for row in rows])

    def _blocks(self, shape: tuple[int, ...]) -> tuple[int, tuple[int, ...]]:
        if not shape or shape[0] % len(self.generators):
            raise ConfigError(
                f"a draw of shape {tuple(shape)} cannot be split among {len(self.generators)} episodes: its first "
                "dimension must hold the same number of rows for every episode"
            )
        return shape[0] // len(self.generators), tuple(shape[1:])

    def normal(self, shape: tuple[int, ...], dtype: torch.dtype = torch.float32) -> torch.Tensor:
        """Standard normal draws, each episode's block of rows from its own stream."""
        return self._fill(torch.randn, shape, dtype)

    def uniform(self, shape: tuple[int, ...], dtype: torch.dtype = torch.float32) -> torch.Tensor:
        """Uniform draws in [0, 1), each episode's block of rows from its own stream."""
        return self._fill(torch.rand, shape, dtype)

    def _fill(self, draw, shape: tuple[int, ...], dtype: torch.dtype) -> torch.Tensor:
        rows, rest = self._blocks(shape)
        return torch.cat([draw((rows, *rest), generator=g, device=g.device, dtype=dtype) for g in self.generators])


Randomness = torch.Generator | StreamView


class EpisodeStreams:
    """One generator per episode of a seed (episodes named by their global index, so a shard keeps its streams)."""

    def __init__(self, seed: int, episodes: Sequence[int], device: str | torch.device = "cpu") -> None:
        self.seed = int(seed)
        self.episodes = [int(k) for k in episodes]
        self.generators = [torch.Generator(device).manual_seed(stream_seed(seed, k)) for k in self.episodes]

    def view(self, rows: Sequence[int] | np.ndarray) -> StreamView:
        """The streams of the batch rows ``rows`` (positions in :attr:`episodes`)."""
        return StreamView([self.generators[int(row)] for row in rows])


def normal(shape: tuple[int, ...], randomness: Randomness, device: torch.device | str | None = None) -> torch.Tensor:
    """Standard normal draws of ``shape`` from a generator or an episode view, moved to ``device``."""
    if isinstance(randomness, StreamView):
        draws = randomness.normal(tuple(shape))
    else:
        draws = torch.randn(shape, generator=randomness, device=randomness.device)
    return draws if device is None else draws.to(device)


def uniform(shape: tuple[int, ...], randomness: Randomness, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """Uniform draws in [0, 1) of ``shape`` from a generator or an episode view (on the generator's device)."""
    if isinstance(randomness, StreamView):
        return randomness.uniform(tuple(shape), dtype)
    return torch.rand(shape, generator=randomness, device=randomness.device, dtype=dtype)


def subset(randomness: Randomness, rows: Sequence[int] | np.ndarray) -> Randomness:
    """The randomness of the episodes at positions ``rows`` (a plain generator is shared, as before)."""
    return randomness.subset(rows) if isinstance(randomness, StreamView) else randomness
