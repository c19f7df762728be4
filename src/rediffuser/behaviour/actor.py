"""The SAC actor as a small NumPy network: a tanh-squashed Gaussian over actions (2 x 256 ReLU by default).

An exported actor is one safetensors file: the weights of every dense layer (``layers.{i}.weight`` as
(in, out), ``layers.{i}.bias``), the mean and log-std heads, and string metadata (algorithm, library versions,
environment id, seed, training step, evaluation return). Loading never executes code.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from safetensors import SafetensorError, safe_open
from safetensors.numpy import load_file, save_file

from rediffuser._io import atomic_path
from rediffuser.errors import CheckpointError

LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0


@dataclass
class TanhGaussianActor:
    """pi(a | s) = tanh(N(mu(s), diag(exp(log_std(s)))^2)), with log_std clipped to [-20, 2] as in SAC."""

    hidden: list[tuple[np.ndarray, np.ndarray]]
    mean_head: tuple[np.ndarray, np.ndarray]
    log_std_head: tuple[np.ndarray, np.ndarray]
    metadata: dict[str, Any] = field(default_factory=dict)

    @property
    def observation_dim(self) -> int:
        return int(self.hidden[0][0].shape[0])

    @property
    def action_dim(self) -> int:
        return int(self.mean_head[0].shape[1])

    def distribution(self, observations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The pre-squash Gaussian's mean and standard deviation for a batch of observations ``[N, obs]``."""
        x = np.asarray(observations, dtype=np.float32)
        if x.ndim != 2 or x.shape[1] != self.observation_dim:
            raise ValueError(f"observations must be [N, {self.observation_dim}], got {list(x.shape)}")
        for weight, bias in self.hidden:
            x = np.maximum(x @ weight + bias, 0.0)
        mean = x @ self.mean_head[0] + self.mean_head[1]
        log_std = np.clip(x @ self.log_std_head[0] + self.log_std_head[1], LOG_STD_MIN, LOG_STD_MAX)
        return mean, np.exp(log_std)

    def sample(self, observations: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Sampled actions (as D4RL rolled its datasets out), ``[N, act]`` in (-1, 1)."""
        mean, std = self.distribution(observations)
        noise = rng.standard_normal(mean.shape, dtype=np.float32)
        return np.tanh(mean + std * noise)

    def mode(self, observations: np.ndarray) -> np.ndarray:
        """The deterministic action tanh(mu(s))."""
        return np.tanh(self.distribution(observations)[0])

    def tensors(self) -> dict[str, np.ndarray]:
        out: dict[str, np.ndarray] = {}
        for i, (weight, bias) in enumerate(self.hidden):
            out[f"layers.{i}.weight"], out[f"layers.{i}.bias"] = weight, bias
        out["mean.weight"], out["mean.bias"] = self.mean_head
        out["log_std.weight"], out["log_std.bias"] = self.log_std_head
        return {key: np.ascontiguousarray(value, dtype=np.float32) for key, value in out.items()}


def save_actor(actor: TanhGaussianActor, path: str | Path) -> Path:
    """Write the actor and its metadata (JSON-encoded values) to one safetensors file, atomically."""
    path = Path(path)
    metadata = {key: json.dumps(value) for key, value in actor.metadata.items()}
    with atomic_path(path, suffix=".safetensors") as tmp:
        save_file(actor.tensors(), str(tmp), metadata=metadata)
    return path


def load_actor(path: str | Path) -> TanhGaussianActor:
    """Read an actor written by :func:`save_actor`; a missing, corrupt or foreign file is a one-line error."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"behaviour actor {path} not found; train one with 'rediffuser behaviour train'")
    try:
        tensors = load_file(str(path))
        with safe_open(str(path), framework="numpy") as handle:
            raw_metadata = handle.metadata() or {}
        metadata = {key: json.loads(value) for key, value in raw_metadata.items()}
    except (SafetensorError, OSError, ValueError) as error:
        raise CheckpointError(f"behaviour actor {path} is unreadable ({error}); re-export it") from None
    try:
        hidden = []
        while f"layers.{len(hidden)}.weight" in tensors:
            i = len(hidden)
            hidden.append((tensors[f"layers.{i}.weight"], tensors[f"layers.{i}.bias"]))
        actor = TanhGaussianActor(
            hidden,
            (tensors["mean.weight"], tensors["mean.bias"]),
            (tensors["log_std.weight"], tensors["log_std.bias"]),
            metadata,
        )
        _check_shapes(actor)
    except (KeyError, IndexError, ValueError) as error:
        raise CheckpointError(f"behaviour actor {path} lacks or mis-shapes a layer ({error}); re-export it") from None
    if not all(np.isfinite(value).all() for value in actor.tensors().values()):
        raise CheckpointError(f"behaviour actor {path} holds NaN or infinite weights; use another snapshot")
    return actor


def _check_shapes(actor: TanhGaussianActor) -> None:
    if not actor.hidden:
        raise ValueError("no hidden layer")
    width = actor.hidden[0][0].shape[0]
    for weight, bias in actor.hidden:
        if weight.ndim != 2 or weight.shape[0] != width or bias.shape != (weight.shape[1],):
            raise ValueError(f"hidden layer of shape {list(weight.shape)} after width {width}")
        width = weight.shape[1]
    for weight, bias in (actor.mean_head, actor.log_std_head):
        if weight.shape != actor.mean_head[0].shape or weight.shape[0] != width or bias.shape != (weight.shape[1],):
            raise ValueError(f"head of shape {list(weight.shape)} after width {width}")
