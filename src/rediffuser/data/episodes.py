"""Episode boundaries of a flat transition array.

An episode ends at a step whose ``terminals`` or ``timeouts`` flag is set; steps after the last such flag form a
trailing partial episode, which is dropped (as D4RL loaders do).
"""

from __future__ import annotations

import numpy as np

from rediffuser.errors import DatasetError


def episode_bounds(terminals: np.ndarray, timeouts: np.ndarray) -> np.ndarray:
    """Return ``(E, 2)`` half-open ``[start, end)`` index pairs of the complete episodes."""
    ends = np.flatnonzero(np.logical_or(terminals, timeouts)) + 1
    if ends.size == 0:
        raise DatasetError(
            "the dataset has no episode end (no terminals or timeouts set); it cannot be split into episodes"
        )
    starts = np.concatenate([[0], ends[:-1]])
    return np.stack([starts, ends], axis=1).astype(np.int64)


def leave_goal_timeouts(observations: np.ndarray, goal: np.ndarray, radius: float = 0.5) -> np.ndarray:
    """Maze2D re-segmentation used by Diffuser: a path ends where the agent leaves the goal region.

    ``timeouts[t] = at_goal[t] and not at_goal[t + 1]`` with ``at_goal`` = distance of (x, y) to ``goal`` below
    ``radius`` (strictly, as the reference). The stored goal-switch timeouts of the dataset are ignored.
    """
    at_goal = np.linalg.norm(observations[:, :2] - np.asarray(goal)[None, :2], axis=-1) < radius
    timeouts = np.zeros(len(observations), dtype=bool)
    timeouts[:-1] = at_goal[:-1] & ~at_goal[1:]
    return timeouts


def split_lengths(bounds: np.ndarray, max_length: int) -> np.ndarray:
    """Cut episodes longer than ``max_length`` into consecutive pieces of at most ``max_length`` steps."""
    pieces: list[tuple[int, int]] = []
    for start, end in bounds:
        for piece_start in range(int(start), int(end), max_length):
            pieces.append((piece_start, min(piece_start + max_length, int(end))))
    return np.asarray(pieces, dtype=np.int64).reshape(-1, 2)
