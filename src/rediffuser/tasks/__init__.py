"""The task registry: one :class:`Task` per benchmark (Maze2D mazes, locomotion robots, KUKA stacking).

>>> from rediffuser.tasks import get_task
>>> get_task("maze2d-umaze").confidence.p
0.2
"""

from rediffuser.tasks import maze2d as _maze2d  # noqa: F401, I001  (registers the tasks, in this order)
from rediffuser.tasks import locomotion as _locomotion  # noqa: F401
from rediffuser.tasks import kuka as _kuka  # noqa: F401
from rediffuser.tasks.base import (
    PRESETS,
    ConfidenceSpec,
    ControlScheme,
    PlanningDefaults,
    Task,
    dataset_level,
    get_task,
    horizon_set,
    register_task,
    task_names,
    task_of_dataset,
    task_of_env,
)

__all__ = [
    "PRESETS",
    "ConfidenceSpec",
    "ControlScheme",
    "PlanningDefaults",
    "Task",
    "dataset_level",
    "get_task",
    "horizon_set",
    "register_task",
    "task_names",
    "task_of_dataset",
    "task_of_env",
]
