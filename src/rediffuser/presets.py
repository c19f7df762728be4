"""Named presets per task family: ``paper`` (the published settings), ``quick`` (minutes to an hour on 2 CPU
cores) and ``tiny`` (tests, seconds).

Task families: ``maze2d-umaze``, ``maze2d-medium``, ``maze2d-large``, ``hopper``, ``walker2d``, ``halfcheetah``.
The family of a dataset is read from its name (``maze2d-umaze-v1``, ``hopper_medium-v2.hdf5``, ...).
"""

from __future__ import annotations

import re
from pathlib import Path

from rediffuser.config import DataConfig, DiffuserConfig, DiffusionConfig, ModelConfig, TrainConfig, ValueConfig
from rediffuser.errors import ConfigError

PRESETS = ("paper", "quick", "tiny")
TASKS = ("maze2d-umaze", "maze2d-medium", "maze2d-large", "hopper", "walker2d", "halfcheetah")

# Published Maze2D settings per maze: (horizon, diffusion steps).
_MAZE2D_PAPER = {"maze2d-umaze": (128, 64), "maze2d-medium": (256, 256), "maze2d-large": (384, 256)}
# Quick-preset training steps per maze: a step costs about 2x (medium) and 3x (large) an umaze step.
_MAZE2D_QUICK_STEPS = {"maze2d-umaze": 25_000, "maze2d-medium": 20_000, "maze2d-large": 15_000}


def task_of(dataset: str | Path) -> str:
    """The task family of a dataset name or file path; raise a clear error when it cannot be told."""
    name = Path(str(dataset)).name.lower().replace("_", "-")
    match = re.search(r"maze2d-(umaze|medium|large)", name)
    if match:
        return f"maze2d-{match.group(1)}"
    for task in ("halfcheetah", "walker2d", "hopper"):
        if task in name:
            return task
    raise ConfigError(
        f"cannot tell the task of dataset '{dataset}' from its name; pass --task with one of {', '.join(TASKS)}"
    )


def task_dims(task: str) -> tuple[int, int]:
    """(observation, action) sizes of a task family: Maze2D (x, y, vx, vy) / (ax, ay); locomotion as D4RL."""
    if task.startswith("maze2d-"):
        return 4, 2
    from rediffuser.envs.locomotion import locomotion_spec

    spec = locomotion_spec(task)
    return spec.observation_dim, spec.action_dim


def require_task_dims(task: str, observation_dim: int, action_dim: int, what: str) -> None:
    """Refuse data or a model whose observation / action sizes are not the task's."""
    expected = task_dims(task)
    if (observation_dim, action_dim) != expected:
        raise ConfigError(
            f"{what} has {observation_dim}-wide observations and {action_dim}-wide actions, but {task} needs "
            f"{expected[0]} and {expected[1]}; use a dataset of this task or pass the right --task"
        )


def _check(task: str, preset: str) -> None:
    if task not in TASKS:
        raise ConfigError(f"unknown task '{task}'; choose one of {', '.join(TASKS)}")
    if preset not in PRESETS:
        raise ConfigError(f"unknown preset '{preset}'; choose one of {', '.join(PRESETS)}")


def _maze2d(task: str, preset: str) -> DiffuserConfig:
    data = DataConfig(normalizer="limits", windows="goal", max_path_length=40_000, maze2d_resegment=True)
    horizon, steps = _MAZE2D_PAPER[task]
    if preset == "paper":
        return DiffuserConfig(
            model=ModelConfig(dim=32, dim_mults=(1, 4, 8)),
            diffusion=DiffusionConfig(horizon, steps, clip_denoised=True, action_weight=1.0),
            data=data,
            train=TrainConfig(steps=2_000_000),
        )
    if preset == "quick":
        # The paper's horizon, diffusion steps, windows and normalizer (sampling is cheap when every episode's
        # plan comes from one batched call); a U-Net of width 16 instead of 32 (0.92M instead of 3.68M
        # parameters, about 2.5x faster per step) trained with batch 32 and no accumulation for 25k (umaze),
        # 20k (medium) or 15k (large) steps instead of 2M steps of batch 2 x 32: about 40 minutes (umaze,
        # measured: 47 minutes with the cores partly shared) to an hour and a quarter on 2 CPU cores.
        return DiffuserConfig(
            model=ModelConfig(dim=16, dim_mults=(1, 4, 8)),
            diffusion=DiffusionConfig(horizon, steps, clip_denoised=True, action_weight=1.0),
            data=data,
            train=TrainConfig(
                steps=_MAZE2D_QUICK_STEPS[task], gradient_accumulation=1, save_every=1_000, log_every=100
            ),
        )
    return DiffuserConfig(
        model=ModelConfig(dim=16, dim_mults=(1, 2)),
        diffusion=DiffusionConfig(16, 8, clip_denoised=True, action_weight=1.0),
        data=data,
        train=_tiny_train(),
    )


def _tiny_train() -> TrainConfig:
    return TrainConfig(
        steps=200, batch_size=16, gradient_accumulation=1, ema_start=50, ema_every=5, save_every=100, log_every=20
    )


def _locomotion(task: str, preset: str) -> DiffuserConfig:
    data = DataConfig(normalizer="gaussian", windows="padded", max_path_length=1000)
    cheetah = task == "halfcheetah"
    if preset == "paper":
        return DiffuserConfig(
            model=ModelConfig(dim=32, dim_mults=(1, 4, 8) if cheetah else (1, 2, 4, 8), attention=cheetah),
            diffusion=DiffusionConfig(4 if cheetah else 32, 20, action_weight=10.0),
            data=data,
            train=TrainConfig(steps=1_000_000),
        )
    if preset == "quick":
        return DiffuserConfig(
            model=ModelConfig(dim=16, dim_mults=(1, 4, 8) if cheetah else (1, 2, 4, 8), attention=cheetah),
            diffusion=DiffusionConfig(4 if cheetah else 32, 20, action_weight=10.0),
            data=data,
            train=TrainConfig(steps=20_000, gradient_accumulation=1, save_every=2_000),
        )
    return DiffuserConfig(
        model=ModelConfig(dim=16, dim_mults=(1, 2)),
        diffusion=DiffusionConfig(8, 8, action_weight=10.0),
        data=data,
        train=_tiny_train(),
    )


def diffuser_preset(task: str, preset: str) -> DiffuserConfig:
    """The Diffuser configuration of ``preset`` for ``task``."""
    _check(task, preset)
    return _maze2d(task, preset) if task.startswith("maze2d") else _locomotion(task, preset)


def value_preset(task: str, preset: str) -> ValueConfig:
    """The value-function configuration of ``preset`` for ``task`` (same windows and schedule as Diffuser)."""
    base = diffuser_preset(task, preset)
    steps = {"paper": 200_000, "quick": 10_000, "tiny": 200}[preset]
    train = TrainConfig(**{**base.train.__dict__, "steps": steps})
    return ValueConfig(model=base.model, diffusion=base.diffusion, data=base.data, train=train)
