"""End-to-end training runs: dataset -> windows -> model -> :class:`Trainer`, with self-describing metadata."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from rediffuser import config as configs
from rediffuser.config import DiffuserConfig, ValueConfig
from rediffuser.data.episodes import leave_goal_timeouts
from rediffuser.data.hdf5 import OfflineDataset
from rediffuser.data.windows import WindowDataset
from rediffuser.diffusion.factory import build_diffusion, build_value
from rediffuser.diffusion.gaussian import GaussianDiffusion, ValueDiffusion
from rediffuser.errors import ConfigError
from rediffuser.presets import require_task_dims
from rediffuser.training.checkpoint import load_checkpoint, require_compatible, require_same_data
from rediffuser.training.trainer import Trainer


def build_windows(
    data: OfflineDataset,
    config: DiffuserConfig | ValueConfig,
    goal: np.ndarray | None = None,
    with_values: bool = False,
) -> WindowDataset:
    """The window dataset a config trains on (Maze2D re-segmentation on leaving ``goal`` when configured)."""
    timeouts = None
    if config.data.maze2d_resegment:
        if goal is None:
            raise ConfigError("Maze2D re-segmentation needs the goal position of the maze; pass --task maze2d-...")
        timeouts = leave_goal_timeouts(data.observations, goal)
    return WindowDataset(
        data,
        horizon=config.diffusion.horizon,
        kind=config.data.windows,  # type: ignore[arg-type]
        normalizer=config.data.normalizer,
        max_path_length=config.data.max_path_length,
        max_start=config.data.max_start,
        min_episode_length=config.data.min_episode_length,
        timeouts=timeouts,
        with_values=with_values,
        discount=config.data.discount,
        termination_penalty=config.data.termination_penalty,
    )


@contextlib.contextmanager
def seeded(seed: int) -> Iterator[None]:
    """Initialise weights from ``seed`` without disturbing the global random state."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        yield


def dataset_meta(data: OfflineDataset, name: str) -> dict[str, Any]:
    """What a checkpoint records about its training data."""
    return {
        "name": name,
        "fingerprint": data.fingerprint(),
        "size": len(data),
        "observation_dim": data.observation_dim,
        "action_dim": data.action_dim,
    }


@dataclass
class TrainingRun:
    """A prepared run: the trainer and what it was built from."""

    trainer: Trainer
    windows: WindowDataset
    model: torch.nn.Module


def prepare_diffuser_run(
    data: OfflineDataset,
    dataset_name: str,
    task: str,
    config: DiffuserConfig,
    out_dir: str | Path,
    device: torch.device,
    goal: np.ndarray | None = None,
    progress: bool = True,
    tensorboard: bool = False,
) -> TrainingRun:
    """Set up Diffuser training (Eq. of the weighted L2 loss in :meth:`GaussianDiffusion.loss`)."""
    require_task_dims(task, data.observation_dim, data.action_dim, f"dataset '{dataset_name}'")
    windows = build_windows(data, config, goal)
    with seeded(config.train.seed):
        diffusion = build_diffusion(config, data.observation_dim, data.action_dim)

    def loss(batch: Any, generator: torch.Generator) -> torch.Tensor:
        return diffusion.loss(batch.trajectories, batch.conditions, generator, batch.shard)

    meta = _run_meta("diffuser", task, config, windows, data, dataset_name)
    trainer = Trainer(diffusion, loss, windows, config.train, out_dir, meta, device, progress, tensorboard)
    return TrainingRun(trainer, windows, diffusion)


def prepare_value_run(
    data: OfflineDataset,
    dataset_name: str,
    task: str,
    config: ValueConfig,
    out_dir: str | Path,
    device: torch.device,
    goal: np.ndarray | None = None,
    diffuser_checkpoint: str | Path | None = None,
    progress: bool = True,
    tensorboard: bool = False,
) -> TrainingRun:
    """Set up value training on noisy windows; optionally check it pairs with a Diffuser checkpoint."""
    require_task_dims(task, data.observation_dim, data.action_dim, f"dataset '{dataset_name}'")
    windows = build_windows(data, config, goal, with_values=True)
    with seeded(config.train.seed):
        value = build_value(config, data.observation_dim, data.action_dim)

    def loss(batch: Any, generator: torch.Generator) -> torch.Tensor:
        return value.loss(batch.trajectories, batch.conditions, batch.values, generator, batch.shard)

    meta = _run_meta("value", task, config, windows, data, dataset_name)
    if diffuser_checkpoint is not None:
        require_compatible(load_checkpoint(diffuser_checkpoint).meta, meta)
    trainer = Trainer(value, loss, windows, config.train, out_dir, meta, device, progress, tensorboard)
    return TrainingRun(trainer, windows, value)


def _run_meta(
    kind: str,
    task: str,
    config: DiffuserConfig | ValueConfig,
    windows: WindowDataset,
    data: OfflineDataset,
    dataset_name: str,
) -> dict[str, Any]:
    return {
        "kind": kind,
        "task": task,
        "config": configs.to_dict(config),
        "normalizer": windows.normalizer.to_dict(),
        "dataset": dataset_meta(data, dataset_name),
    }


def load_diffusion_model(
    path: str | Path, device: torch.device | str = "cpu", fingerprint: str | None = None
) -> tuple[GaussianDiffusion, dict[str, Any]]:
    """Load a Diffuser checkpoint's EMA weights (never unpickling); optionally check its dataset fingerprint."""
    return _load_model(path, "diffuser", DiffuserConfig, build_diffusion, device, fingerprint)  # type: ignore[return-value]


def load_value_model(
    path: str | Path, device: torch.device | str = "cpu", fingerprint: str | None = None
) -> tuple[ValueDiffusion, dict[str, Any]]:
    """Load a value checkpoint's EMA weights; optionally check its dataset fingerprint."""
    return _load_model(path, "value", ValueConfig, build_value, device, fingerprint)  # type: ignore[return-value]


def _load_model(
    path: str | Path,
    kind: str,
    config_cls: type,
    build: Callable[..., torch.nn.Module],
    device: torch.device | str,
    fingerprint: str | None,
) -> tuple[torch.nn.Module, dict[str, Any]]:
    from rediffuser.errors import CheckpointError

    checkpoint = load_checkpoint(path)
    if checkpoint.kind != kind:
        raise CheckpointError(f"{checkpoint.path} is a '{checkpoint.kind}' checkpoint, but a '{kind}' one is needed")
    if fingerprint is not None:
        require_same_data(checkpoint.meta, fingerprint)
    config = configs.from_dict(config_cls, checkpoint.meta["config"])
    dataset = checkpoint.meta["dataset"]
    model = build(config, dataset["observation_dim"], dataset["action_dim"])
    try:
        model.load_state_dict(checkpoint.state_dict("ema"))
    except RuntimeError as error:
        raise CheckpointError(
            f"{checkpoint.path} does not fit the model its config describes ({str(error).splitlines()[0]}); "
            "the checkpoint is corrupt or from an incompatible version"
        ) from None
    return model.to(device).eval(), checkpoint.meta
