"""Environments: Maze2D (``rediffuser/maze2d-*`` Gymnasium ids, registered on ``import rediffuser``), the
MuJoCo locomotion tasks (Gymnasium's ``*-v4`` ids, :mod:`rediffuser.envs.locomotion`) and KUKA block stacking
(``rediffuser/kuka-stacking-v0`` on pybullet, :mod:`rediffuser.envs.kuka`).

Pass ``multi_task=True`` to ``gymnasium.make`` for a random Maze2D target at every reset.
"""

from __future__ import annotations

from rediffuser._registration import register_all, register_maze2d
from rediffuser.envs.maze2d import Maze2DEnv, normalized_score

__all__ = ["Maze2DEnv", "normalized_score", "register_all", "register_maze2d"]

register_all()
