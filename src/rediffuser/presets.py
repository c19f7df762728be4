"""Named presets per task: ``paper`` (the published settings), ``quick`` (minutes to an hour on 2 CPU cores) and
``tiny`` (tests, seconds). Each task's presets live in its task file (:mod:`rediffuser.tasks`); these functions
look them up by task name.

The task of a dataset is read from its name (``maze2d-umaze-v1``, ``hopper_medium-v2.hdf5``, ...).
"""

from __future__ import annotations

from pathlib import Path

from rediffuser.config import DiffuserConfig, ValueConfig
from rediffuser.tasks import PRESETS, get_task, task_names, task_of_dataset

__all__ = ["PRESETS", "TASKS", "diffuser_preset", "require_task_dims", "task_dims", "task_of", "value_preset"]

TASKS = task_names()


def task_of(dataset: str | Path) -> str:
    """The task of a dataset name or file path; a clear error when it cannot be told."""
    return task_of_dataset(dataset).name


def task_dims(task: str) -> tuple[int, int]:
    """(observation, action) sizes of a task."""
    found = get_task(task)
    return found.observation_dim, found.action_dim


def require_task_dims(task: str, observation_dim: int, action_dim: int, what: str) -> None:
    """Refuse data or a model whose observation / action sizes are not the task's."""
    get_task(task).require_dims(observation_dim, action_dim, what)


def diffuser_preset(task: str, preset: str) -> DiffuserConfig:
    """The Diffuser configuration of ``preset`` for ``task``."""
    return get_task(task).diffuser_preset(preset)


def value_preset(task: str, preset: str) -> ValueConfig:
    """The value-function configuration of ``preset`` for ``task`` (same windows and schedule as Diffuser)."""
    return get_task(task).value_preset(preset)
