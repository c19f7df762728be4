"""Helpers shared by the command modules: dataset opening, config overrides and their help text."""

from __future__ import annotations

import numpy as np

from rediffuser.config import field_docs
from rediffuser.data.hdf5 import OfflineDataset, load_d4rl
from rediffuser.errors import ConfigError


def open_dataset(spec: str, progress: bool = True) -> tuple[OfflineDataset, str]:
    """Load a dataset given as a file path or a known name (generated once and cached); return it and its name."""
    from rediffuser.data.registry import canonical_dataset_name, resolve_dataset

    path = resolve_dataset(spec, progress=progress)
    return load_d4rl(path), canonical_dataset_name(spec) or path.name


def task_goal(task: str) -> np.ndarray | None:
    """The fixed goal (x, y) of a Maze2D task, used to re-segment its dataset; ``None`` for other tasks."""
    if not task.startswith("maze2d-"):
        return None
    from rediffuser.envs.maze2d import goal_xy

    return np.asarray(goal_xy(task.split("-", 1)[1]), dtype=np.float64)


def unique_seeds(seeds: list[int], option: str = "--seeds") -> list[int]:
    """The seeds as given; a seed named twice would count one run as two, so it is refused."""
    repeated = sorted({seed for seed in seeds if seeds.count(seed) > 1})
    if repeated:
        raise ConfigError(f"{option} names seed {', '.join(map(str, repeated))} more than once; list each seed once")
    return list(seeds)


def overrides_help(config_cls: type) -> str:
    """The ``--set`` help: every config field with its type and documentation."""
    rows = "; ".join(f"{name} ({kind}): {text}" for name, kind, text in field_docs(config_cls))
    return f"Override a config field as section.field=value (repeatable). Fields: {rows}"
