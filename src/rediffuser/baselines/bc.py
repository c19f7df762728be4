"""Behaviour cloning: the baseline every locomotion table reports beside the planners.

An MLP maps the normalized observation to an action in (-1, 1) (``tanh`` output) and is fitted by mean squared
error to the dataset's actions, ``L = E ||pi(normalize(s)) - a||^2``. It trains with the project's trainer (EMA,
exact resume, self-describing checkpoints of kind ``bc``) and acts deterministically.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from rediffuser import config as configs
from rediffuser.config import TrainConfig, doc
from rediffuser.data.hdf5 import OfflineDataset
from rediffuser.data.normalizers import GaussianNormalizer
from rediffuser.errors import CheckpointError, ConfigError
from rediffuser.presets import require_task_dims
from rediffuser.training.checkpoint import load_checkpoint
from rediffuser.training.runs import dataset_meta, seeded
from rediffuser.training.trainer import Trainer

BC_KIND = "bc"


@dataclass
class BCModelConfig:
    """The behaviour-cloning network."""

    hidden: int = doc(256, "width of each hidden layer")
    layers: int = doc(2, "number of hidden ReLU layers")


@dataclass
class BCConfig:
    """Everything that defines a behaviour-cloning run."""

    model: BCModelConfig = field(default_factory=BCModelConfig)
    train: TrainConfig = field(
        default_factory=lambda: TrainConfig(
            steps=200_000, batch_size=256, learning_rate=3e-4, gradient_accumulation=1, ema_start=1000
        )
    )


BC_PRESETS = ("paper", "quick", "tiny")


def bc_preset(preset: str) -> BCConfig:
    """``paper``: 200k steps of batch 256 (a common BC budget); ``quick``: 20k; ``tiny``: tests."""
    if preset not in BC_PRESETS:
        raise ConfigError(f"unknown preset '{preset}'; choose one of {', '.join(BC_PRESETS)}")
    config = BCConfig()
    if preset == "quick":
        config.train.steps, config.train.save_every = 20_000, 5_000
    elif preset == "tiny":
        config.model.hidden = 16
        config.train = TrainConfig(steps=60, batch_size=32, learning_rate=1e-3, gradient_accumulation=1,
                                   ema_start=10, save_every=30, log_every=10)  # fmt: skip
    return config


class BCPolicy(nn.Module):
    """``a = tanh(MLP(normalize(s)))``; :meth:`act` takes raw observations as NumPy and returns NumPy actions."""

    def __init__(self, observation_dim: int, action_dim: int, hidden: int, layers: int) -> None:
        super().__init__()
        if hidden < 1 or layers < 1:
            raise ConfigError(f"bc model.hidden and model.layers must be positive, got {hidden} and {layers}")
        widths = [observation_dim] + [hidden] * layers
        blocks: list[nn.Module] = []
        for n_in, n_out in itertools.pairwise(widths):
            blocks += [nn.Linear(n_in, n_out), nn.ReLU()]
        self.net = nn.Sequential(*blocks, nn.Linear(widths[-1], action_dim), nn.Tanh())
        self.register_buffer("shift", torch.zeros(observation_dim))
        self.register_buffer("scale", torch.ones(observation_dim))

    def forward(self, normalized_observations: torch.Tensor) -> torch.Tensor:
        return self.net(normalized_observations)

    @torch.no_grad()
    def act(self, observations: np.ndarray) -> np.ndarray:
        x = torch.as_tensor(np.asarray(observations, dtype=np.float32), device=self.shift.device)
        return self((x - self.shift) / self.scale).cpu().numpy()


@dataclass
class TransitionBatch:
    observations: torch.Tensor
    actions: torch.Tensor

    def to(self, device: torch.device | str) -> TransitionBatch:
        return TransitionBatch(self.observations.to(device), self.actions.to(device))


class Transitions:
    """Normalized observations and their actions; :meth:`sample` draws a batch with replacement."""

    def __init__(self, data: OfflineDataset, normalizer: GaussianNormalizer) -> None:
        observation_part = normalizer.select(slice(0, data.observation_dim))
        self.observations = torch.as_tensor(observation_part.normalize(data.observations), dtype=torch.float32)
        self.actions = torch.as_tensor(data.actions, dtype=torch.float32)

    def sample(self, batch_size: int, rng: np.random.Generator) -> TransitionBatch:
        rows = torch.as_tensor(rng.integers(0, len(self.actions), size=batch_size))
        return TransitionBatch(self.observations[rows], self.actions[rows])


def prepare_bc_run(
    data: OfflineDataset, dataset_name: str, task: str, config: BCConfig, out_dir: str | Path,
    device: torch.device | str = "cpu", progress: bool = True, tensorboard: bool = False,
) -> Trainer:  # fmt: skip
    """A trainer for behaviour cloning on ``data`` (the normalizer covers [observation, action], as every
    checkpoint's does; the policy uses the observation part)."""
    require_task_dims(task, data.observation_dim, data.action_dim, f"dataset '{dataset_name}'")
    normalizer = GaussianNormalizer.fit(np.concatenate([data.observations, data.actions], axis=1))
    with seeded(config.train.seed):
        policy = BCPolicy(data.observation_dim, data.action_dim, config.model.hidden, config.model.layers)
    observation_part = normalizer.select(slice(0, data.observation_dim))
    policy.shift.copy_(torch.as_tensor(observation_part.shift, dtype=torch.float32))
    policy.scale.copy_(torch.as_tensor(observation_part.scale, dtype=torch.float32))

    def loss(batch: TransitionBatch, generator: torch.Generator) -> torch.Tensor:
        return ((policy(batch.observations) - batch.actions) ** 2).sum(dim=-1).mean()

    meta: dict[str, Any] = {
        "kind": BC_KIND,
        "task": task,
        "config": configs.to_dict(config),
        "normalizer": normalizer.to_dict(),
        "dataset": dataset_meta(data, dataset_name),
    }
    return Trainer(policy, loss, Transitions(data, normalizer), config.train, out_dir, meta, device, progress,
                   tensorboard)  # fmt: skip


def load_bc_policy(path: str | Path, device: torch.device | str = "cpu") -> tuple[BCPolicy, dict[str, Any]]:
    """Load a BC checkpoint's EMA weights (never unpickling)."""
    checkpoint = load_checkpoint(path)
    if checkpoint.kind != BC_KIND:
        raise CheckpointError(f"{checkpoint.path} is a '{checkpoint.kind}' checkpoint, but a 'bc' one is needed")
    config = configs.from_dict(BCConfig, checkpoint.meta["config"])
    dataset = checkpoint.meta["dataset"]
    policy = BCPolicy(dataset["observation_dim"], dataset["action_dim"], config.model.hidden, config.model.layers)
    try:
        policy.load_state_dict(checkpoint.state_dict("ema"))
    except RuntimeError as error:
        raise CheckpointError(
            f"{checkpoint.path} does not fit the BC network its config describes ({str(error).splitlines()[0]})"
        ) from None
    return policy.to(device).eval(), checkpoint.meta
