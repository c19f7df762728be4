"""Environments: Maze2D (``rediffuser/maze2d-*`` Gymnasium ids, registered on ``import rediffuser``) and the
MuJoCo locomotion tasks (Gymnasium's ``*-v4`` ids, :mod:`rediffuser.envs.locomotion`).

Pass ``multi_task=True`` to ``gymnasium.make`` for a random Maze2D target at every reset.
"""

from __future__ import annotations

from rediffuser._registration import register_maze2d
from rediffuser.envs.maze2d import Maze2DEnv, normalized_score

__all__ = ["Maze2DEnv", "normalized_score", "register_maze2d"]

register_maze2d()
