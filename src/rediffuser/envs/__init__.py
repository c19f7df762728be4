"""Environments. Importing this package registers the Maze2D ids with Gymnasium:

``rediffuser/maze2d-{umaze,medium,large}-v1`` (sparse reward) and ``rediffuser/maze2d-*-dense-v1``, with D4RL's
time limits 300 / 600 / 800 steps. Pass ``multi_task=True`` to ``gymnasium.make`` for a random target at every
reset.
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

from rediffuser.envs.maze2d import MAX_EPISODE_STEPS, REWARD_TYPES, Maze2DEnv, env_name_for, normalized_score

__all__ = ["Maze2DEnv", "normalized_score", "register_maze2d"]


def register_maze2d() -> list[str]:
    """Register every Maze2D id with Gymnasium (idempotent); return the ids."""
    ids = []
    for maze, steps in MAX_EPISODE_STEPS.items():
        for reward_type in REWARD_TYPES:
            env_id = f"rediffuser/{env_name_for(maze, reward_type)}"
            if env_id not in registry:
                register(
                    id=env_id,
                    entry_point="rediffuser.envs.maze2d:Maze2DEnv",
                    max_episode_steps=steps,
                    kwargs={"maze": maze, "reward_type": reward_type},
                )
            ids.append(env_id)
    return ids


register_maze2d()
