"""The Gymnasium ids this package provides, registered on ``import rediffuser`` (needs only Gymnasium).

``rediffuser/maze2d-{umaze,medium,large}-v1`` (sparse reward) and ``rediffuser/maze2d-*-dense-v1``, with D4RL's
time limits 300 / 600 / 800 steps; ``rediffuser/kuka-stacking-v0`` (pybullet, 3 plans of 128 states). The
environment classes are imported only when ``gymnasium.make`` builds one.
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

MAZE2D_TIME_LIMITS: dict[str, int] = {"umaze": 300, "medium": 600, "large": 800}
MAZE2D_REWARD_TYPES: tuple[str, ...] = ("sparse", "dense")


def register_maze2d() -> list[str]:
    """Register every Maze2D id with Gymnasium (idempotent); return the ids."""
    ids = []
    for maze, steps in MAZE2D_TIME_LIMITS.items():
        for reward_type in MAZE2D_REWARD_TYPES:
            env_id = f"rediffuser/maze2d-{maze}{'-dense' if reward_type == 'dense' else ''}-v1"
            if env_id not in registry:
                register(
                    id=env_id,
                    entry_point="rediffuser.envs.maze2d:Maze2DEnv",
                    max_episode_steps=steps,
                    kwargs={"maze": maze, "reward_type": reward_type},
                )
            ids.append(env_id)
    return ids


KUKA_ID = "rediffuser/kuka-stacking-v0"


def register_all() -> list[str]:
    """Register every id this package provides (Maze2D and KUKA stacking; idempotent); return the ids."""
    ids = register_maze2d()
    if KUKA_ID not in registry:
        register(id=KUKA_ID, entry_point="rediffuser.envs.kuka:KukaStackingEnv", max_episode_steps=3 * 128)
    return [*ids, KUKA_ID]
